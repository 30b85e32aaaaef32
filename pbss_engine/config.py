"""The run configuration: a typed dataclass tree, loaded from and saved to JSON.

Every parameter of a run lives here, with its default; CLI flags override a ``--config`` file and
the config in force is saved with the run. Unknown keys and bad values are errors naming them.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from pbss_engine.errors import ConfigError
from pbss_engine.mesh.decompose import DecompositionConfig
from pbss_engine.mesh.load import BODIES_POLICIES, BodiesPolicy
from pbss_engine.metric import MetricConfig
from pbss_engine.sampling import SamplerConfig
from pbss_engine.sampling.prefilter import PrefilterConfig
from pbss_engine.trials.runner import GRAVITY_SETS, TrialConfig
from pbss_engine.trials.scene import PhysicsConfig

RunMode = Literal["hst", "hmt", "interactive"]  # hst/hmt: deprecated (hst = one worker, hmt = the default)
# where trials run (pbss run/batch --executor; RunConfig.backend, the key config files have used)
Backend = Literal["threads", "processes", "ray"]
ExecutorName = Backend
PhysicsBackendName = Literal["mujoco", "warp"]  # which engine steps them: pbss_engine.sim.PhysicsBackend


@dataclass(frozen=True)
class RunConfig:
    object: str = ""
    gripper: str = "franka_hand"
    scale: float | None = None
    fit_to_gripper: bool = False  # EGAD-style: largest extent to the opening, smallest ≤ 0.8×
    bodies: BodiesPolicy = "refuse"  # a mesh of several disconnected bodies: refuse, largest, merge
    mode: RunMode = "hmt"
    backend: Backend = "threads"  # where trials run: orchestration.executors (threads | processes | ray)
    physics_backend: PhysicsBackendName = "mujoco"
    workers: int = 0  # 0 = every core
    seed: int = 0  # the run's one seed: the sampler's (sampler.seed always equals it) and the subset's
    out: str = ""
    max_candidates: int = 0  # 0 = all; otherwise a seeded random subset of this size
    chunk_size: int = 64  # candidates per resumable part (and per `pbss batch` work unit)
    # stop each trial once its label is decided under `metric` (trial.stop_when_decided follows it):
    # on the paper table's EGAD set 0.67x the physics steps, 99.8 % of outcomes as with whole trials
    # (docs/benchmarks.md); off by default, so re-scoring under other thresholds stays exact
    early_stop: bool = False
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    # candidates predicted to fail, set aside before physics (off: pbss_engine/sampling/prefilter.py, docs/benchmarks.md)
    prefilter: PrefilterConfig = field(default_factory=PrefilterConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)
    trial: TrialConfig = field(default_factory=TrialConfig)
    metric: MetricConfig = field(default_factory=MetricConfig)

    def __post_init__(self) -> None:
        _check_run(self)
        if self.sampler.seed != self.seed:  # one seed: the sampler draws with the run's, and says so
            object.__setattr__(self, "sampler", dataclasses.replace(self.sampler, seed=self.seed))
        decide = self.metric if self.early_stop else None  # trials stop under the thresholds that label them
        if self.trial.stop_when_decided != decide:
            object.__setattr__(self, "trial", dataclasses.replace(self.trial, stop_when_decided=decide))

    def to_json(self) -> dict[str, Any]:
        return to_jsonable(self)  # type: ignore[no-any-return]


def _check_run(c: RunConfig) -> None:
    if c.workers < 0:
        raise ConfigError(f"workers must be ≥ 0 (0 = every core), got {c.workers}")
    if c.chunk_size < 1:
        raise ConfigError(f"chunk_size must be ≥ 1 (candidates per resumable part), got {c.chunk_size}")
    if c.max_candidates < 0:
        raise ConfigError(f"max_candidates must be ≥ 0 (0 = all), got {c.max_candidates}")
    if not 0 <= c.seed < 2**63:
        raise ConfigError(f"seed must be an integer in [0, 2^63), got {c.seed}")
    if c.scale is not None and not (c.scale > 0 and math.isfinite(c.scale)):
        raise ConfigError(f"scale must be a positive number (file units to metres, e.g. 0.001 for mm), got {c.scale}")
    if c.bodies not in BODIES_POLICIES:
        raise ConfigError(f"bodies must be one of {', '.join(BODIES_POLICIES)}, got {c.bodies!r}")
    if c.mode not in get_args(RunMode):
        raise ConfigError(f"mode must be one of {', '.join(get_args(RunMode))}, got {c.mode!r}")
    if c.backend not in get_args(Backend):
        raise ConfigError(f"backend must be one of {', '.join(get_args(Backend))}, got {c.backend!r}")
    if c.physics_backend not in get_args(PhysicsBackendName):
        raise ConfigError(f"physics_backend must be one of {', '.join(get_args(PhysicsBackendName))}, "
                          f"got {c.physics_backend!r}")
    if not c.gripper:
        raise ConfigError("gripper must not be empty: give a name (see `pbss grippers`), an MJCF path or menagerie:<robot>")


def to_jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("omit_empty") and not getattr(obj, f.name))}
    if isinstance(obj, tuple | list):
        return [to_jsonable(x) for x in obj]
    return obj


def _convert(value: Any, tp: Any, where: str) -> Any:
    """``value`` (from JSON) as the field type ``tp``; ConfigError naming ``where`` when it is not one."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return _convert_union(value, get_args(tp), where)
    if origin is Literal:
        return _check_choice(value, get_args(tp), where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be an object with keys, got {value!r}")
        return from_dict(tp, value, where)  # type: ignore[arg-type]
    if origin is tuple:
        return _convert_tuple(value, get_args(tp), where)
    if tp in (bool, int, float, str):
        return _SCALARS[tp](value, where)
    return value  # Any, and what JSON gives as it is


def _convert_union(value: Any, args: tuple[Any, ...], where: str) -> Any:
    """``value`` as the first of ``args`` that takes it (the first one's error when none does)."""
    if value is None and type(None) in args:
        return None
    errors = []
    for a in args:
        if a is type(None):
            continue
        try:
            return _convert(value, a, where)
        except ConfigError as e:
            errors.append(str(e))
    raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")


def _check_choice(value: Any, choices: tuple[Any, ...], where: str) -> Any:
    if value not in choices:
        raise ConfigError(f"{where} must be one of {', '.join(map(str, choices))}, got {value!r}")
    return value


def _convert_tuple(value: Any, args: tuple[Any, ...], where: str) -> tuple[Any, ...]:
    """A list as ``tuple[args]``: of any length for ``tuple[X, ...]``, else of exactly ``len(args)``."""
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{where} must be a list, got {value!r}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(f"{where} must have {len(args)} elements, got {len(value)}")
    return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))


def _check_bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{where} must be true or false, got {value!r}")
    return value


def _check_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where} must be an integer, got {value!r}")
    return value


def _to_float(value: Any, where: str) -> float:
    """A JSON number as a finite float (an integer too large for a float is not finite)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    return number


def _check_str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, got {value!r}")
    return value


_SCALARS: dict[type, Callable[[Any, str], Any]] = {bool: _check_bool, int: _check_int, float: _to_float,
                                                   str: _check_str}


def _unknown_key(path: str, key: str, names: list[str]) -> ConfigError:
    near = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
    if near:
        return ConfigError(f"unknown config key '{path}': did you mean '{near[0]}'?")
    return ConfigError(f"unknown config key '{path}': valid keys here are {', '.join(names)}")


def _prefixed(where: str, message: str) -> str:
    """``message`` about section ``where``, which it names unless it already does."""
    if not where or message.startswith((where + ".", where + ":", where + " ")):
        return message
    return f"{where}: {message}"


def from_dict(cls: type, data: dict[str, Any], where: str = "") -> Any:
    """Build dataclass ``cls`` from a JSON dict; unknown keys and bad values raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'the config'} must be an object with keys, got {data!r:.80}")
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        if key not in names:
            raise _unknown_key(path, str(key), names)
        if cls is TrialConfig and key == "gravity" and isinstance(value, str):
            if value not in GRAVITY_SETS:
                raise ConfigError(f"{path} must be a list of directions or one of {', '.join(GRAVITY_SETS)}, got '{value}'")
            kwargs[key] = GRAVITY_SETS[value]
            continue
        kwargs[key] = _convert(value, hints[key], path)
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(_prefixed(where, str(e))) from None
    except TypeError as e:
        raise ConfigError(f"{where or 'config'}: {e}") from None


# keys of a config file that name files: relative ones are relative to the config file's folder
_PATH_KEYS = ("object", "gripper")


def _resolve_paths(data: dict[str, Any], folder: Path) -> None:
    from pbss_engine.gripper.registry import is_mjcf_path

    for key in _PATH_KEYS:
        value = data.get(key)
        if not isinstance(value, str) or not value or Path(value).is_absolute():
            continue
        if key == "gripper" and not is_mjcf_path(value):
            continue  # a registry or menagerie name
        data[key] = os.path.normpath(folder / value)


def _read_json(p: Path) -> dict[str, Any]:
    if not p.exists():
        raise ConfigError(f"config file '{p}' does not exist: give the path to a JSON config")
    if not p.is_file():
        raise ConfigError(f"config file '{p}' is not a file: give the path to a JSON config")
    try:
        data = json.loads(p.read_bytes().decode("utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read config file '{p}' ({e.strerror or e}): check its permissions") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file '{p}' is not UTF-8 text: save it as a JSON file") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"config file '{p}' is not valid JSON: {e.msg} at line {e.lineno}, column {e.colno}") from None
    except RecursionError:
        raise ConfigError(f"config file '{p}' nests too deeply: a PBSS config has two levels") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file '{p}' must hold a JSON object ({{...}}), got {type(data).__name__}")
    return data


def load_config(path: str | Path | None, overrides: dict[str, Any] | None = None) -> RunConfig:
    """Config file (JSON) if given, then dotted-key overrides (``{"sampler.num_samples": 100}``).

    Relative ``object`` and gripper MJCF paths inside the file are relative to the file's
    folder; overrides (the command line's flags) are taken as they are.
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        data = _read_json(p)
        _resolve_paths(data, p.parent)
        _check_one_seed(data)
        if isinstance(data.get("sampler"), dict):
            data["sampler"].pop("seed", None)  # it equals the file's seed (or is 0): seed alone says it
    for dotted, value in (overrides or {}).items():
        if value is None:
            continue
        node = data
        *parents, leaf = dotted.split(".")
        for i, part in enumerate(parents):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                section = ".".join(parents[: i + 1])
                raise ConfigError(f"{section} must be an object with keys (it holds {dotted}), got {child!r:.80}")
            node = child
        node[leaf] = value
    _check_one_seed(data)
    cfg = typing.cast(RunConfig, from_dict(RunConfig, data))
    if cfg.metric.extra:  # an unknown metric fails here, naming the valid ones, before anything runs
        from pbss_engine.metric.registry import get_metric

        for name in cfg.metric.extra:
            get_metric(name)
    return cfg


def _check_one_seed(data: dict[str, Any]) -> None:
    """A run has one seed, ``seed``; a ``sampler.seed`` set to anything else would be ignored.

    ``sampler.seed`` equal to ``seed``, or 0 (its default, as in config files saved before it was
    kept equal to ``seed``), is accepted; the run then records ``seed`` in both places.
    """
    sampler = data.get("sampler")
    if not isinstance(sampler, dict) or "seed" not in sampler:
        return
    given, seed = sampler["seed"], data.get("seed", RunConfig.seed)
    if given not in (seed, 0):
        raise ConfigError(f"sampler.seed ({given!r}) differs from seed ({seed!r}): a run has one seed, the top-level "
                          "'seed' (--seed), which the sampler and the --max-candidates subset use; set 'seed' and "
                          "drop sampler.seed")


def save_config(cfg: RunConfig) -> str:
    return json.dumps(cfg.to_json(), indent=2)
