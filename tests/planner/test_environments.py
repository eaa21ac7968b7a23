"""The task fields evaluation reads without the training module (cavshield.planner.environments), and the
planner's import graph: training imports evaluation, never the other way round."""

import ast
import dataclasses
from pathlib import Path

import pytest
import torch

from cavshield.planner.checkpoint import load_checkpoint, save_atomic  # noqa: E402
from cavshield.planner.environments import TASK_DEFAULTS, task_args  # noqa: E402
from cavshield.planner.evaluate import EvalConfig, evaluate  # noqa: E402
from cavshield.planner.train_maddpg import Args, main  # noqa: E402
from tests.planner.configs import tiny_args
from tests.planner.fake_env import factory

PLANNER = Path(__file__).resolve().parents[2] / "planner"


def test_task_defaults_are_the_training_defaults():
    """Every field of TASK_DEFAULTS has the default of the Args field of the same name."""
    defaults = {f.name: f.default for f in dataclasses.fields(Args)}
    assert {name: defaults[name] for name in TASK_DEFAULTS} == TASK_DEFAULTS


def test_task_args_take_the_saved_fields_then_the_overrides():
    """Saved fields replace the defaults, overrides replace both; shielded follows algo unless overridden."""
    task = task_args({"density": 0.5, "algo": "maddpg", "learning_rate": 0.1}, steps=7)
    assert (task.density, task.steps, task.n_vehicles, task.shielded) == (0.5, 7, 30, False)
    assert not hasattr(task, "learning_rate")
    assert task_args({}, shielded=False).shielded is False and task_args({}).shielded is True


def planner_imports() -> dict[str, set[str]]:
    """Module → the cavshield.planner modules it imports anywhere (module level or inside functions)."""
    graph = {}
    for path in PLANNER.glob("*.py"):
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            names += [alias.name for alias in node.names] if isinstance(node, ast.Import) else []
            found |= {name.split(".")[2] for name in names if name.startswith("cavshield.planner.")}
        graph[path.stem] = found - {path.stem}
    return graph


def closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for module in graph.get(todo.pop(), ()):
            if module not in seen:
                seen.add(module)
                todo.append(module)
    return seen


def test_the_planner_import_graph_has_no_cycle():
    """No planner module reaches itself through its imports, lazy ones included."""
    graph = planner_imports()
    assert {module for module in graph if module in closure(graph, module)} == set()


def test_evaluation_does_not_import_training():
    """evaluate reaches none of the training modules; training (through selection) imports evaluate."""
    graph = planner_imports()
    assert closure(graph, "evaluate").isdisjoint({"train_maddpg", "selection", "learner", "losses", "cli"})
    assert "evaluate" in closure(graph, "train_maddpg")


def test_a_checkpoint_without_the_newer_fields_still_evaluates(tmp_path):
    """A checkpoint whose args lack the prior and episode-end fields evaluates as one with the actor alone
    (β = 0) and the task defaults; the file records no module path, only tensors and plain values."""
    args = tiny_args(
        tmp_path,
        episodes=1,
        buffer_size=1000,
        actor_update="gumbel",
        incentive_features=False,
        time_feature=False,
        explore_guide=0.0,
        policy_prior="none",
        prior_bonus=0.0,
        eval_every=0,
    )
    main(args, factory())
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    for name in ("prior_bonus", "policy_prior", "prior_threshold", "terminate_on_collision", "collision_penalty"):
        del saved["args"][name]
    save_atomic(saved, tmp_path / "old.pt")
    config = EvalConfig(episodes=4, steps=10, num_envs=4, seed=5)
    old = evaluate(dataclasses.replace(config, policy=str(tmp_path / "old.pt")), factory())
    new = evaluate(dataclasses.replace(config, policy=str(tmp_path / "run" / "checkpoint.pt")), factory())
    assert old["average_velocity_mps"] == new["average_velocity_mps"] and old["comfort"] == new["comfort"]
    assert all(isinstance(v, (torch.Tensor, int, float, str, bool, type(None))) for v in saved["args"].values())


@pytest.mark.parametrize("field,value", [("cav_ratio", 1.5), ("density", -1.0), ("density", float("nan"))])
def test_eval_config_checks_the_scenario_overrides(field, value):
    with pytest.raises(ValueError, match=f"EvalConfig.{field}"):
        EvalConfig(**{field: value})


def test_the_cav_controller_of_a_task_reaches_the_simulator():
    """cooperative (the default) builds the shield-gap law with the run's shield parameters, idm the HDVs' IDM; a
    saved run that does not record the field followed with IDM; a bad name is refused naming the field."""
    from cavshield.env.simulator import IDMParams
    from cavshield.env.vehicles.cooperative import CooperativeParams
    from cavshield.planner.environments import make_env

    cooperative = make_env(task_args({}, num_envs=1, steps=2), batch_size=1, seed=0).sim.cav_controller
    assert isinstance(cooperative, CooperativeParams)
    assert cooperative.shield == make_env(task_args({}), batch_size=1, seed=0).freeway.shield
    assert isinstance(make_env(task_args({}, cav_controller="idm"), batch_size=1, seed=0).sim.cav_controller, IDMParams)
    assert task_args({"density": 0.3}).cav_controller == "idm" and task_args({}).cav_controller == "cooperative"
    assert task_args({"cav_controller": "cooperative"}).cav_controller == "cooperative"
    with pytest.raises(ValueError, match="Args.cav_controller"):
        Args(cav_controller="cacc")
    with pytest.raises(ValueError, match="EvalConfig.cav_controller"):
        EvalConfig(cav_controller="cacc")
