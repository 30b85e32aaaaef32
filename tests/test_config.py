"""The run config: one seed, and the config saved is the config used."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pbss_engine.config import RunConfig, from_dict, load_config, save_config
from pbss_engine.errors import ConfigError


def test_the_run_seed_is_the_samplers_and_is_recorded(tmp_path: Path) -> None:
    cfg = load_config(None, {"seed": 7})
    assert cfg.seed == cfg.sampler.seed == 7
    saved = json.loads(save_config(cfg))
    assert saved["seed"] == saved["sampler"]["seed"] == 7  # config.json says what the sampler drew with
    assert from_dict(RunConfig, saved) == cfg
    p = tmp_path / "config.json"
    p.write_text(save_config(cfg))
    assert load_config(p) == cfg  # a run's config.json loads back as a --config
    assert load_config(p, {"seed": 9}).sampler.seed == 9  # --seed on top of it


def test_the_default_config_is_unchanged() -> None:
    d = RunConfig().to_json()
    assert d["seed"] == d["sampler"]["seed"] == 0


@pytest.mark.parametrize(("data", "over"), [
    ({"sampler": {"seed": 5}}, {}),  # would have been silently replaced by seed 0
    ({"seed": 1, "sampler": {"seed": 5}}, {}),
    ({"sampler": {"seed": 5}}, {"seed": 3}),  # --seed against the file's sampler.seed
])
def test_a_second_seed_is_refused(tmp_path: Path, data: dict[str, object], over: dict[str, object]) -> None:
    p = tmp_path / "c.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"sampler\.seed \(5\) differs from seed .*set 'seed'"):
        load_config(p, over)


@pytest.mark.parametrize("data", [{"seed": 4, "sampler": {"seed": 4}}, {"seed": 4, "sampler": {"seed": 0}}])
def test_an_agreeing_or_default_sampler_seed_is_accepted(tmp_path: Path, data: dict[str, object]) -> None:
    p = tmp_path / "c.json"
    p.write_text(json.dumps(data))
    cfg = load_config(p)
    assert cfg.seed == cfg.sampler.seed == 4


def test_replace_keeps_one_seed() -> None:
    from dataclasses import replace

    cfg = replace(load_config(None, {"seed": 2}), seed=11)
    assert cfg.sampler.seed == 11


@pytest.mark.parametrize(("key", "choices"), [("backend", ("threads", "processes", "ray")), ("mode", ("hst", "hmt", "interactive")),
                                              ("physics_backend", ("mujoco", "warp"))])
def test_where_and_how_trials_run_are_validated_in_the_config(key: str, choices: tuple[str, ...]) -> None:
    for c in choices:
        assert getattr(load_config(None, {key: c}), key) == c
    with pytest.raises(ConfigError, match=f"{key} must be one of {', '.join(choices)}, got 'gpu'"):
        load_config(None, {key: "gpu"})


def test_the_command_line_offers_the_configs_choices() -> None:
    """The flags' choices are read from the config's Literal types: one list of each."""
    import argparse
    from typing import get_args

    from pbss_engine.cli import build_parser
    from pbss_engine.config import Backend, ExecutorName, PhysicsBackendName, RunMode

    parser = build_parser([])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))

    def choices(command: str, flag: str) -> tuple[str, ...]:
        action = next(a for a in sub.choices[command]._actions if flag in a.option_strings)
        return tuple(action.choices or ())

    assert choices("run", "--executor") == get_args(Backend) == get_args(ExecutorName)
    assert choices("run", "--backend") == tuple(b for b in get_args(Backend) if b != "ray")  # deprecated alias
    assert choices("run", "--mode") == get_args(RunMode)
    assert choices("run", "--physics") == get_args(PhysicsBackendName)
    assert choices("batch", "--executor") == (*get_args(ExecutorName), "local")  # local: deprecated alias


def test_a_batch_objects_state_is_an_enum() -> None:
    from pbss_engine.orchestration.batch import ObjectState, ObjectStatus

    st = ObjectStatus("a", "/a.obj", ObjectState.FAILED, error="x")
    assert st.to_json()["status"] == "failed"
    assert [s.value for s in ObjectState] == ["done", "failed"]


def test_overrides_have_one_seed_too() -> None:
    assert load_config(None, {"seed": 4, "sampler.seed": 4}).sampler.seed == 4
    with pytest.raises(ConfigError, match=r"sampler\.seed \(4\) differs from seed \(0\)"):
        load_config(None, {"sampler.seed": 4})  # e.g. the Python API's sampler={"seed": 4}
