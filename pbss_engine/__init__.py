"""PBSS engine: physics-based self-supervised grasp pose detection (library, no visualisation).

The Python API (``pbss_engine.api``, documented in docs/api.md)::

    import pbss_engine as pbss

    run = pbss.run("part.stl", gripper="franka_hand", out="recordings/part")  # -> Run
    run.grasps.gripper_in_object        # (n, 4, 4) float, g_ref in the object frame [m]
    run.rescore(pos_th=0.0005)          # -> Run, re-labelled without simulating
    pbss.open_run("recordings/part")    # -> Run, a finished run folder
    pbss.open_dataset("datasets/mine")  # -> Dataset, a `pbss batch` folder

The other names below come from the stages, for scripts that need one of them alone. The stages
are subpackages, lowest first (docs/architecture.md; tests/test_architecture.py keeps the imports
pointing down): ``sim`` (the simulator interface and its backends), ``metric.movement`` (the
paper's score), ``mesh`` (load, mass, decomposition), ``gripper`` (registry, frames), ``sampling``
(GPD-style candidates, pre-filter), ``trials`` (scene, protocol, runner → trajectories),
``metric`` (extension metrics), ``io`` (every file format, other tools' grasp files),
``orchestration`` (a run and a batch, where trials run, ``pbss validate``) and ``eval`` (the
paper's evaluation).
"""

__version__ = "0.1.0"

_LAZY = {
    "run": "pbss_engine.api",
    "open_run": "pbss_engine.api",
    "open_dataset": "pbss_engine.api",
    "Run": "pbss_engine.api",
    "Grasps": "pbss_engine.api",
    "Dataset": "pbss_engine.api",
    "evaluate_run": "pbss_engine.eval.evaluate",
    "write_report": "pbss_engine.eval.report",
    "SimilarityConfig": "pbss_engine.eval.similarity",
    "analytic_grasps": "pbss_engine.eval.similarity",
    "reference_set": "pbss_engine.eval.similarity",
    "parse_shape": "pbss_engine.eval.similarity",
    "off_centring": "pbss_engine.eval.centring",
    "robustness": "pbss_engine.eval.robustness",
    "DEFAULT_PERTURBATIONS": "pbss_engine.eval.robustness",
    "FanoutObserver": "pbss_engine.orchestration.run_folder",
    "Prepared": "pbss_engine.orchestration.run_folder",
    "RunFolder": "pbss_engine.orchestration.run_folder",
    "prepare": "pbss_engine.orchestration.run_folder",
    "BatchItem": "pbss_engine.orchestration.batch",
    "collect_objects": "pbss_engine.orchestration.batch",
    "run_batch": "pbss_engine.orchestration.batch",
    "LocalExecutor": "pbss_engine.orchestration.executors",
    "ThreadExecutor": "pbss_engine.orchestration.executors",
    "ProcessExecutor": "pbss_engine.orchestration.executors",
    "RayExecutor": "pbss_engine.orchestration.executors",
    "make_executor": "pbss_engine.orchestration.executors",
    "read_grasps_h5": "pbss_engine.io.grasps",
    "write_grasps_h5": "pbss_engine.io.grasps",
    "ExternalGrasps": "pbss_engine.io.interchange",
    "export_run": "pbss_engine.io.interchange",
    "read_grasps": "pbss_engine.io.interchange",
    "ValidationResult": "pbss_engine.orchestration.validate",
    "validate_poses": "pbss_engine.orchestration.validate",
    "gripper_frames": "pbss_engine.gripper.frames",
    "JawDimensions": "pbss_engine.gripper.parallel_jaw",
    "write_parallel_jaw": "pbss_engine.gripper.parallel_jaw",
    "Cancelled": "pbss_engine.errors",
    "CacheError": "pbss_engine.errors",
    "run_candidates": "pbss_engine.orchestration.run_folder",
    "CandidateResult": "pbss_engine.io.results",
    "RunObserver": "pbss_engine.orchestration.run_folder",
    "load_run": "pbss_engine.orchestration.run_folder",
    "rescore_run": "pbss_engine.orchestration.run_folder",
    "run_pipeline": "pbss_engine.orchestration.stages",
    "score_candidates": "pbss_engine.orchestration.run_folder",
    "Candidate": "pbss_engine.sampling",
    "ConfigError": "pbss_engine.errors",
    "DecompositionConfig": "pbss_engine.mesh.decompose",
    "GRAVITY_SETS": "pbss_engine.trials.runner",
    "Grasp": "pbss_engine.io.grasps",
    "GraspSet": "pbss_engine.io.grasps",
    "Gripper": "pbss_engine.gripper.registry",
    "GripperError": "pbss_engine.errors",
    "HandGeometry": "pbss_engine.gripper.registry",
    "InputError": "pbss_engine.errors",
    "MATERIALS": "pbss_engine.mesh.load",
    "MeshError": "pbss_engine.errors",
    "MetricConfig": "pbss_engine.metric",
    "Metric": "pbss_engine.metric",
    "MetricContext": "pbss_engine.metric",
    "MetricField": "pbss_engine.metric",
    "metric_names": "pbss_engine.metric",
    "register_metric": "pbss_engine.metric",
    "ObjectMesh": "pbss_engine.mesh.load",
    "Outcome": "pbss_engine.metric",
    "PbssError": "pbss_engine.errors",
    "PhysicsConfig": "pbss_engine.trials.scene",
    "Pose": "pbss_engine.transforms",
    "RunConfig": "pbss_engine.config",
    "SamplerConfig": "pbss_engine.sampling",
    "Scene": "pbss_engine.trials.scene",
    "Score": "pbss_engine.metric",
    "Trajectory": "pbss_engine.trials.runner",
    "TrialConfig": "pbss_engine.trials.runner",
    "TrialRunner": "pbss_engine.trials.runner",
    "decompose": "pbss_engine.mesh.decompose",
    "gripper_names": "pbss_engine.gripper.registry",
    "load_candidates": "pbss_engine.io.candidates",
    "load_config": "pbss_engine.config",
    "load_gripper": "pbss_engine.gripper.registry",
    "load_mesh": "pbss_engine.mesh.load",
    "load_scene": "pbss_engine.trials.scene",
    "prepare_scene": "pbss_engine.trials.scene",
    "read_grasps_xml": "pbss_engine.io.grasps",
    "sample_candidates": "pbss_engine.sampling",
    "save_candidates": "pbss_engine.io.candidates",
    "score_poses": "pbss_engine.metric",
    "write_grasps_xml": "pbss_engine.io.grasps",
}


def __getattr__(name: str) -> object:
    """Re-exports load on first use, so ``import pbss_engine.cli`` stays light and does not pick
    MuJoCo's OpenGL backend before the CLI has set ``MUJOCO_GL``."""
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pbss_engine' has no attribute '{name}'")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    # the Python API (docs/api.md)
    "run",
    "open_run",
    "open_dataset",
    "Run",
    "Grasps",
    "Dataset",
    # the stages
    "DEFAULT_PERTURBATIONS",
    "FanoutObserver",
    "Prepared",
    "RunFolder",
    "prepare",
    "BatchItem",
    "collect_objects",
    "run_batch",
    "LocalExecutor",
    "ProcessExecutor",
    "RayExecutor",
    "ThreadExecutor",
    "make_executor",
    "read_grasps_h5",
    "write_grasps_h5",
    "ExternalGrasps",
    "export_run",
    "read_grasps",
    "ValidationResult",
    "validate_poses",
    "gripper_frames",
    "JawDimensions",
    "write_parallel_jaw",
    "Cancelled",
    "CacheError",
    "SimilarityConfig",
    "analytic_grasps",
    "evaluate_run",
    "off_centring",
    "parse_shape",
    "reference_set",
    "robustness",
    "run_candidates",
    "write_report",
    "GRAVITY_SETS",
    "MATERIALS",
    "Candidate",
    "CandidateResult",
    "ConfigError",
    "DecompositionConfig",
    "Grasp",
    "GraspSet",
    "Gripper",
    "GripperError",
    "HandGeometry",
    "InputError",
    "MeshError",
    "Metric",
    "MetricConfig",
    "MetricContext",
    "MetricField",
    "metric_names",
    "register_metric",
    "ObjectMesh",
    "Outcome",
    "PbssError",
    "PhysicsConfig",
    "Pose",
    "RunConfig",
    "RunObserver",
    "SamplerConfig",
    "Scene",
    "Score",
    "Trajectory",
    "TrialConfig",
    "TrialRunner",
    "__version__",
    "decompose",
    "gripper_names",
    "load_candidates",
    "load_config",
    "load_gripper",
    "load_mesh",
    "load_run",
    "load_scene",
    "prepare_scene",
    "read_grasps_xml",
    "rescore_run",
    "run_pipeline",
    "sample_candidates",
    "save_candidates",
    "score_candidates",
    "score_poses",
    "write_grasps_xml",
]
