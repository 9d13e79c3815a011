"""`standup sweep`: a grid sweep trains its points' seeds, writes the table and the plot, and
resumes; a random search draws the same points each time, within their bounds; bad sweeps are
refused naming the key."""

from __future__ import annotations

import json
from argparse import Namespace

import pytest

from standup.config import default_path
from standup.daemon.training import sweep as sweepcmd


def test_a_sweep_writes_its_table_and_plot_and_resumes(tmp_path, capsys):
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'train = "{default_path("train.toml")}"\ntrials = 2\nseeds = 2\n'
                     '[parameters]\n"agent_kind" = ["plain"]\n"plain.time_limit" = [0.2, 0.3]\n')
    args = Namespace(config=str(sweep), out=str(tmp_path / "out"), workers=2, ray=None, trials=None,
                     seeds=None, json=False)
    assert sweepcmd.main(args) == 0
    out = tmp_path / "out"
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0] == ("point,agent_kind,plain.time_limit,seeds,runs_reaching_target,trials_to_target,"
                       "stand_up_rate,late_rate")
    assert [r.split(",")[2] for r in rows[1:]] == ["0.2", "0.3"]
    table = json.loads((out / "results.json").read_text())
    assert [sorted(row["per_seed"]) for row in table] == [["0", "1"], ["0", "1"]]
    assert (out / "sweep.png").stat().st_size > 0 and (out / "point_1" / "learning_curve.png").exists()
    said = capsys.readouterr().out
    assert "sweep: 2 points x 2 seeds x 2 trials" in said and "None" not in said
    # again: every seed is read back from its checkpoint, nothing more is run
    assert sweepcmd.main(args) == 0
    said = capsys.readouterr().out
    assert said.count("resuming from its checkpoint at trial 2") == 4
    assert len((out / "point_0" / "seed_1" / "trials.jsonl").read_text().splitlines()) == 2
    # another sweep into the same directory is refused
    sweep.write_text(sweep.read_text().replace("[0.2, 0.3]", "[0.25]"))
    with pytest.raises(ValueError, match="holds another sweep"):
        sweepcmd.main(args)


def test_random_search_draws_the_same_points_within_their_bounds(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'train = "{default_path("train.toml")}"\nsearch = "random"\nsamples = 5\n[parameters]\n'
                     '"agent.actor_critic.alpha_a" = {low = 0.005, high = 0.05, log = true}\n'
                     '"agent.noise.m1" = {low = 100, high = 400}\n"agent.reach" = ["ball", "cell"]\n')
    cfg, params = sweepcmd.load_sweep(sweep)
    pts = sweepcmd.points(cfg, params)
    assert pts == sweepcmd.points(cfg, params) and len(pts) == 5
    assert all(0.005 <= p["agent.actor_critic.alpha_a"] <= 0.05 and isinstance(p["agent.noise.m1"], int)
               and p["agent.reach"] in ("ball", "cell") for p in pts)
    tcfg, _ = sweepcmd.point_config(sweep, cfg, pts[0])
    assert tcfg.agent.actor_critic.alpha_a == pts[0]["agent.actor_critic.alpha_a"] and tcfg.trials == 300
    with pytest.raises(Exception, match="agent.noise.nope: unknown key"):
        sweepcmd.point_config(sweep, cfg, {"agent.noise.nope": 1.0})
    sweep.write_text('[parameters]\n"agent.noise.sigma1" = {low = 0.1, high = 0.2}\n')
    with pytest.raises(Exception, match="a grid takes a list of values"):
        sweepcmd.load_sweep(sweep)
