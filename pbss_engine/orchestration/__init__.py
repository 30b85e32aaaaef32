"""Orchestration: the one path from a run config to a run folder, for one object or many.

- :mod:`~pbss_engine.orchestration.executors`: where work units run (this process's threads,
  worker processes, Ray), each executor owning the trial runners it keeps.
- :mod:`~pbss_engine.orchestration.stages`: one object through prepare → sample → simulate →
  score → write; ``pbss run`` is a batch of one, ``pbss batch`` loops objects over the same code.

(Not ``pbss_engine/run/``: a subpackage named ``run`` would replace the ``pbss_engine.run`` API
function as an attribute of the package as soon as it is imported.)
"""
