"""The files a run reads and writes, one module per format, each read and written in its module.

``candidates`` (candidates.json), ``trajectories`` (trajectories.npz and the parts of a run going on),
``results`` (results.json), ``grasps`` (grasps.xml, grasps.npz, grasps.h5 and the flat table),
``confirmations`` (confirmations.json + confirmations.npz) and ``run_record`` (run.json). Every
file is written atomically (:func:`pbss_engine.fileio.atomic_write_bytes`) and its bytes depend
only on what it holds. These modules never import the pipeline: it imports them.
"""
