"""bench/reproduce.py: every chapter-3 experiment's configuration builds an agent that runs on
the simulated robot (one learning step each; the reproductions themselves are long)."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from standup.daemon.training import train as traincmd
from standup.learning.hierarchy import HierarchicalAgent
from standup.learning.plain import PlainAgent

BENCH = Path(__file__).resolve().parents[2] / "bench" / "reproduce.py"
spec = importlib.util.spec_from_file_location("reproduce", BENCH)
reproduce = importlib.util.module_from_spec(spec)
spec.loader.exec_module(reproduce)


@pytest.mark.parametrize("exp", sorted(reproduce.THESIS))
def test_experiment_config_builds_and_steps(exp):
    from standup.sim_bus.learning_env import SimLearningEnv

    cfg = reproduce.config_for(exp)
    agent = traincmd.new_agent(cfg, 0, traincmd.default_path("train.toml").parent)
    env = SimLearningEnv(seed=0, one_joint=cfg.one_joint, learning_dt=cfg.learning_dt)
    cmd = agent.start_trial(env.reset())
    assert agent.step(env.advance(cmd)) is not None
    if exp == "E3":
        assert isinstance(agent, PlainAgent) and cfg.trials == 2000
        p = cfg.plain
        assert (p.noise.m1, p.noise.m2, p.noise.sigma1, p.actor_critic.v1) == (1000, 1500, 0.3, 0.0)
        assert p.hip_range_deg == (-150.0, 0.0)
        return
    assert isinstance(agent, HierarchicalAgent)
    if exp in ("E6", "E6b", "E6g", "E6gs", "E6gJ", "E6gJs", "E6gJf", "E7", "E7h"):
        p = agent.params
        assert (p.upper, p.hold_learning, p.qlambda.lam, p.fall_reward, p.reach_deg) == ("smdp", True, 0.0, -1.0, 10.0)
        assert p.actor_critic.alpha_l > 0.0 and not cfg.one_joint
        # E6b, E6g: every option learns 4.41's term on every angle and rate from a PD, ranked by
        # its own reward, explored where it fails; E6, E7 the final's on the pitch
        b6 = exp in ("E6b", "E6g", "E6gs", "E6gJ", "E6gJs", "E6gJf", "E7h")
        assert (p.linear_modules, p.actor_critic.linear_inputs) == (("all", "all") if b6 else ("final", "pitch"))
        assert (p.linear_score, p.linear_explore, any(p.linear_pd_deg)) == \
            (("lower", "failing", True) if b6 else ("upper", "every", False))
        assert agent.q.q.any() == (exp in ("E7", "E7h"))   # seeded by the teacher's via-points
        # E6g: a fixed route of grid postures, each a one-step move of the upper level's action set
        routed = exp.startswith("E6g")
        assert (len(p.route_deg) == 7) == routed
        if routed:
            assert all(np.allclose(agent.grid.point(agent.grid.cell(np.radians(u))), np.radians(u)) for u in p.route_deg)
            steps = np.abs(np.diff(np.array(p.route_deg), axis=0)) / (30.0, 50.0, 25.0)
            assert np.all(steps <= 1.0 + 1e-9)            # one step of the grid apart
            # route J bends the knee on the foot where route H keeps it straight
            assert (p.route_deg[3][2] == 25.0) == (exp in ("E6gJ", "E6gJs", "E6gJf"))
            assert p.final_linear_sigma == ((0.5, 0.15) if exp == "E6gJf" else (0.0, 0.0))
        if b6:    # E6gs, E6gJs: the linear term's spread wider (learning.actor_critic's defaults)
            assert (p.actor_critic.linear_sigma, p.actor_critic.linear_sigma_min) == \
                ((0.5, 0.15) if exp in ("E6gs", "E6gJs") else (0.3, 0.05))
        return
    if exp == "E7r":
        p = agent.params
        # the teacher's first via-point (its fold), then upright; the final option's linear term
        assert p.route_deg[-1] == (0.0, 0.0, 0.0) and len(p.route_deg) == 2
        assert p.route_deg[0][1] < -100.0 and p.linear_modules == "final" and p.actor_critic.alpha_l > 0.0
        assert cfg.randomize.mass > 0.0 and cfg.stop_after_successes == 10
        return
    if exp in ("E1", "E1b", "E1c", "E1d", "E1e", "E1f", "E1g", "E1h", "E1cell", "E1r15", "E1r20"):
        assert agent.grid.shape == (4, 4, 2) and not cfg.one_joint
        p = agent.params
        assert (p.upper, p.qlambda.gamma, p.use_r_sub) == ("qlambda", 0.5, True)
        # E1b: E6b's lower level under chapter 3's upper level
        assert (p.linear_score, any(p.linear_pd_deg), p.hold_learning) == \
            (("lower", True, True) if exp in ("E1b", "E1c", "E1d", "E1e", "E1f", "E1g", "E1h") else ("upper", False, False))
        assert p.qlambda.beta_per_trial == (0.05 if exp in ("E1c", "E1d") else 0.2)
        population = {"E1d": 8, "E1e": 8, "E1g": 8, "E1h": 8, "E1f": 6, "E1b": 16, "E1c": 16}
        assert p.actor_critic.linear_population == population.get(exp, 32)
        if exp in ("E1b", "E1c", "E1d", "E1e", "E1f", "E1g", "E1h"):     # E1g: E6gJs's wider spread; E1h: the final's
            assert (p.actor_critic.linear_sigma, p.actor_critic.linear_sigma_min) == \
                ((0.5, 0.15) if exp == "E1g" else (0.3, 0.05))
            assert p.final_linear_sigma == ((0.5, 0.15) if exp == "E1h" else (0.0, 0.0))
        assert agent.params.reach == ("cell" if exp == "E1cell" else "ball")
        assert agent.reach == pytest.approx(math.radians({"E1r15": 15.0, "E1r20": 20.0}.get(exp, 10.0)))
        return
    assert cfg.one_joint and cfg.trials == 1000 and agent.params.noise.sigma1 == 0.3
    dtheta1 = {"E2a": 25, "E2ar15": 25, "E2b": 30, "E2c": 50, "E4": 30}[exp]
    assert agent.reach == pytest.approx(math.radians(15.0 if exp == "E2ar15" else 10.0))
    assert agent.grid.shape == (4, 150 // dtheta1 + 1)
    assert agent.grid.step == pytest.approx([math.radians(30), math.radians(dtheta1)])
    if exp == "E4":
        p = agent.params
        assert not p.use_r_sub and (p.noise.sigma0, p.noise.sigma2) == (0.3, 0.3)
        # sigma = 0.3 min[1, max[0, V1 - V]] stays 0.3 for V up to 1
        assert p.actor_critic.v1 - 1.0 >= 1.0


def test_groups_name_known_experiments():
    assert all(e in reproduce.THESIS for g in reproduce.GROUPS.values() for e in g)


def _trials(path: Path, n: int, stood_every: int = 3) -> None:
    """n trial records as `standup train` writes them (the fields the summary reads)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rows, successes = [], 0
    for t in range(1, n + 1):
        stood = t % stood_every == 0
        successes += stood
        rows.append({"trial": t, "outcome": "stood" if stood else "fell", "successes": successes,
                     "subgoals": 3, "duration": 4.0, "path": [[-90.0, -60.0, 20.0], [0.0, 0.0, 0.0]],
                     "achieved": 1 + stood, "performance": 0.5})
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_summary_only_leaves_a_summary_alone_when_only_its_date_would_change(tmp_path, capsys):
    runs, results = tmp_path / "runs", tmp_path / "results"
    argv = ["E1", "--summary-only", "--seeds", "2", "--runs", str(runs), "--results", str(results)]
    # no runs (a fresh clone): refused, nothing written over the tracked files
    assert reproduce.main(argv) == 2
    assert "no runs of E1 in" in capsys.readouterr().err and not results.exists()
    for seed in (0, 1):
        _trials(runs / "E1" / f"seed_{seed}" / "trials.jsonl", 40)
    assert reproduce.main(argv) == 0 and "written:" in capsys.readouterr().out
    summary, curve = results / "E1.json", results / "E1_learning_curve.png"
    # as if written on another day by the full command: only date and command differ
    res = json.loads(summary.read_text())
    res.update(date="2000-01-01", command="python bench/reproduce.py E1")
    summary.write_text(json.dumps(res, indent=1) + "\n")
    before = (summary.read_bytes(), curve.read_bytes(), curve.stat().st_mtime_ns)
    assert reproduce.main(argv) == 0 and "unchanged:" in capsys.readouterr().out
    assert (summary.read_bytes(), curve.read_bytes(), curve.stat().st_mtime_ns) == before
    # the runs went on: the summary and the curve follow
    _trials(runs / "E1" / "seed_1" / "trials.jsonl", 50)
    assert reproduce.main(argv) == 0 and "written:" in capsys.readouterr().out
    assert json.loads(summary.read_text())["runs"][1]["trials_run"] == 50
    assert curve.read_bytes() != before[1]
