"""PBSS engine: physics-based self-supervised grasp pose detection (library, no visualisation).

Stages, one module each: ``mesh`` (load, units, repair, CoACD), ``gripper`` (registry, import),
``sampling`` (GPD-style candidates), ``scene`` (MjSpec → MjModel), ``trial`` (simulation →
trajectories), ``metric`` (trajectories → scores and outcomes), ``export`` (XML and npz),
``pipeline`` (the whole run), ``evaluate`` (the paper's metrics).
"""

__version__ = "0.1.0"

from pbss_engine.config import RunConfig, load_config
from pbss_engine.errors import ConfigError, GripperError, InputError, MeshError, PbssError
from pbss_engine.export import Grasp, GraspSet, read_grasps_xml, write_grasps_xml
from pbss_engine.gripper import Gripper, HandGeometry, gripper_names, load_gripper
from pbss_engine.mesh import MATERIALS, DecompositionConfig, ObjectMesh, decompose, load_mesh
from pbss_engine.metric import MetricConfig, Outcome, Score, score_poses
from pbss_engine.pipeline import (
    CandidateResult,
    RunObserver,
    load_run,
    rescore_run,
    run_pipeline,
    score_candidates,
)
from pbss_engine.sampling import Candidate, SamplerConfig, load_candidates, sample_candidates, save_candidates
from pbss_engine.scene import PhysicsConfig, Scene, load_scene, prepare_scene
from pbss_engine.transforms import Pose
from pbss_engine.trial import GRAVITY_SETS, Trajectory, TrialConfig, TrialRunner

__all__ = [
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
    "MetricConfig",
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
