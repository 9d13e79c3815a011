"""The learning session's guard (daemon/sessions/guard.py): the best weights kept, a fallback to them
when the stand-up rate drops, the noise shrunk, each decision in the trial's row. On a real
agent, then through a session on the simulated robot's bus whose learner is made to degrade."""

from __future__ import annotations

import json

import numpy as np
import pytest

from standup.config import default_path
from standup.config.loader import ConfigError
from standup.daemon.controllers.learned import LearnerStore
from standup.daemon.runtime.config import LearningConfig, load_daemon_config
from standup.daemon.runtime.states import State
from standup.daemon.sessions.guard import SessionGuard
from standup.daemon.sessions.session import LearningSession, prepare_session
from standup.daemon.sessions.trials import SessionRunner
from standup.learning.hierarchy import agent_state
from standup.learning.weights import load_weights, read_weights
from tests.daemon.conftest import QUICK_RESET, request, run_ticks


def demo_agent():
    path = default_path("demo-weights.npz")
    return load_weights(path, read_weights(path)[0]["robot_fingerprint"])[0]


def actor_weights(agent) -> dict[str, np.ndarray]:
    return {k: v for k, v in agent_state(agent)[1].items() if k.endswith(("_weights", "_linear"))}


def test_the_guard_credits_the_start_keeps_a_better_window_and_falls_back_to_it():
    agent = demo_agent()
    g = SessionGuard(window=4, margin=0.25, shrink=0.5)
    g.start(agent)
    start = actor_weights(agent)
    decisions = [g.after_trial(agent, s) for s in (True, True, False, True)]
    assert decisions[:3] == [None, None, None] and decisions[3].info == {"event": "start rate", "rate": 0.75, "window": 4}
    # learning changes the weights; a better window makes them the best
    first = next(iter(agent.modules.values()))
    first.ac.linear += 0.5
    assert [g.after_trial(agent, True) for _ in range(2)] == [None, None]    # 0.75 twice: no better
    d = g.after_trial(agent, True)
    assert d.info["event"] == "best" and d.info["rate"] == 1.0 and d.agent is None
    better = actor_weights(agent)
    assert any(not np.array_equal(better[k], start[k]) for k in start)
    # then they go bad: two falls in four is more than 0.25 below 1.0
    first.ac.linear -= 3.0
    agent.trials, agent.successes = 40, 12
    sigma1 = agent.params.noise.sigma1
    assert g.after_trial(agent, False) is None                        # 0.75: within the margin
    d = g.after_trial(agent, False)
    assert d.info["event"] == "fallback" and d.info["rate"] == 0.5 and d.info["best_rate"] == 1.0
    new = d.agent
    assert all(np.array_equal(actor_weights(new)[k], better[k]) for k in better)    # the best's, exactly
    assert (new.trials, new.successes, new.rng) == (40, 12, agent.rng)               # the session's counts go on
    assert new.params.noise.sigma1 == pytest.approx(0.5 * sigma1) and d.info["noise_scale"] == 0.5
    spread = agent_state(agent)[1]
    for key, arr in agent_state(new)[1].items():         # the linear term explores half as wide
        if key.endswith("_linear_spread"):
            assert np.allclose(arr, 0.5 * spread[key]) and arr.any()
    assert g.rate is None                                             # a fresh window judges the restored weights
    assert g.finish(new) is None                                      # no full window since


def test_the_guard_ends_a_session_on_its_best_weights_when_the_last_window_fell_below():
    agent = demo_agent()
    g = SessionGuard(window=2, margin=1.0, shrink=1.0)              # never a fallback during the session
    agent.trials = 0                                                # a session counts from 0
    g.start(agent)
    start = actor_weights(agent)
    g.after_trial(agent, True), g.after_trial(agent, True)          # the start stands 2 of 2
    next(iter(agent.modules.values())).ac.linear += 1.0
    agent.trials = 9
    g.after_trial(agent, False), g.after_trial(agent, True)         # 0.5
    d = g.finish(agent)
    assert d.info["event"] == "end on best" and d.info["best_trial"] == 0
    assert all(np.array_equal(actor_weights(d.agent)[k], start[k]) for k in start)
    assert d.agent.params.noise == agent.params.noise               # the end shrinks nothing


@pytest.mark.parametrize("drop_after", [0, 3])
def test_a_resumed_guard_goes_on_from_its_rows_as_the_one_before_it(drop_after):
    rng = np.random.default_rng(3)
    agent = demo_agent()
    agent.trials = 0
    g = SessionGuard(window=5, margin=0.3, shrink=0.5, drop_after=drop_after)
    g.start(agent)
    rows = []
    first = next(iter(agent.modules.values()))
    for trial in range(1, 61):
        agent.trials = trial
        stood = bool(rng.random() < (0.9 if trial < 20 or trial > 40 else 0.2))
        d = g.after_trial(agent, stood)
        rows.append({"trial": trial, "outcome": "stood" if stood else "fell"} | ({"guard": d.info} if d else {}))
        if d is not None and d.agent is not None:
            agent = d.agent
            first = next(iter(agent.modules.values()))
        first.ac.linear += 0.01                      # learning moves the weights every trial
    events = [r["guard"]["event"] for r in rows if "guard" in r]
    assert "fallback" in events and "start rate" in events        # the sequence tests both
    assert ("drop best" in events) == bool(drop_after)            # the bad stretch: the best did not stand again
    resumed = SessionGuard(window=5, margin=0.3, shrink=0.5, drop_after=drop_after)
    resumed.resume(agent, rows, g.best)
    state = ("best_rate", "best_trial", "fallbacks", "best_fallbacks", "shrinks", "luckless", "restored")
    assert [getattr(resumed, k) for k in state] == [getattr(g, k) for k in state]
    assert list(resumed.outcomes) == list(g.outcomes)
    assert resumed.noise_scale == g.noise_scale
    assert (g.noise_scale < 1.0) == (not drop_after)              # a drop gives the exploration back
    # the same next decisions from here on
    for stood in (False, False, False, True, False, False):
        a, b = g.after_trial(agent, stood), resumed.after_trial(agent, stood)
        assert (a and a.info) == (b and b.info)
    # a run that ended on its best weights emptied the window
    ended = SessionGuard(window=5, margin=0.3, shrink=0.5)
    ended.resume(agent, rows, g.best, ended_on_best=True)
    assert ended.rate is None and len(ended.outcomes) == 0


def test_one_lucky_stand_up_is_not_a_best_to_fall_back_to():
    """From scratch: the start stands 0 of 5, one lucky stand-up makes a best of 0.2, and the
    falls after it would (with min_stand_ups 1) fall back to those weights window after window,
    halving the exploration each time. With 2 the session learns on, its exploration whole; a
    best of 2 stand-ups is then fallen back to."""
    outcomes = [False] * 5 + [True] + [False] * 24 + [True, True] + [False] * 8
    events = {}
    for need in (1, 2):
        agent = demo_agent()
        sigma1 = agent.params.noise.sigma1
        g = SessionGuard(window=5, margin=0.1, shrink=0.5, min_stand_ups=need, drop_after=0)
        g.start(agent)
        seen = []
        for trial, stood in enumerate(outcomes, 1):
            agent.trials = trial
            d = g.after_trial(agent, stood)
            if d is not None:
                seen.append((trial, d.info["event"]))
                agent = d.agent or agent
        events[need] = (seen, agent.params.noise.sigma1 / sigma1)
    one, scale_one = events[1]
    two, scale_two = events[2]
    assert [e for _, e in one].count("fallback") == 5 and scale_one == pytest.approx(0.5 ** 5)
    # with 2: no fallback to the 0.2 best; the 0.4 best (trial 32) is fallen back to when the
    # rate falls more than the margin below it (trial 36: 1 of 5), and only then is the
    # exploration halved
    assert [t for t, e in two if e == "fallback"] == [36] and scale_two == pytest.approx(0.5)
    assert (6, "best") in two and (32, "best") in two


def run_guard(outcomes, **kw):
    """The guard after each of `outcomes` on the bundled weights: its (trial, event) list, the
    noise's factor against the start's, the guard and the agent it left."""
    agent = demo_agent()
    sigma1 = agent.params.noise.sigma1
    g = SessionGuard(**({"window": 5, "margin": 0.1, "shrink": 0.5} | kw))
    g.start(agent)
    seen, rows = [], []
    for trial, stood in enumerate(outcomes, 1):
        agent.trials = trial
        d = g.after_trial(agent, stood)
        rows.append({"trial": trial, "outcome": "stood" if stood else "fell"} | ({"guard": d.info} if d else {}))
        if d is not None:
            seen.append((trial, d.info["event"]))
            agent = d.agent or agent
    return seen, agent.params.noise.sigma1 / sigma1, g, agent, rows


def test_a_best_that_does_not_stand_again_is_dropped_and_the_exploration_given_back():
    """From scratch: two lucky stand-ups make a best of 0.4; restored, its weights stand 0 of 5
    three windows in a row: it is dropped, the noise back at the session's own, the next window a
    fresh start rate. drop_after 0 keeps the old rule: a fallback a window, the noise halved each."""
    outcomes = [False] * 5 + [True, True] + [False] * 40
    seen, scale, g, agent, rows = run_guard(outcomes, min_stand_ups=2)
    assert [e for _, e in seen] == ["start rate", "best", "best", "fallback", "fallback", "fallback", "drop best",
                                    "start rate"]
    drop = rows[seen[6][0] - 1]["guard"]
    assert drop["best_rate"] == 0.4 and drop["luckless"] == 3 and scale == 1.0 and g.noise_scale == 1.0
    assert g.best_rate == 0.0 and g.fallbacks == 3
    # the spread the best explored with, not the shrunk one
    best_spread = {k: v for k, v in g.best[1].items() if k.endswith("_linear_spread")}
    assert best_spread and all(np.array_equal(agent_state(agent)[1][k], v) for k, v in best_spread.items())
    # a resumed guard replays the drop
    resumed = SessionGuard(window=5, margin=0.1, shrink=0.5)
    resumed.resume(agent, rows, g.best)
    state = ("best_rate", "best_trial", "fallbacks", "best_fallbacks", "shrinks", "luckless", "restored")
    assert [getattr(resumed, k) for k in state] == [getattr(g, k) for k in state]
    assert list(resumed.outcomes) == list(g.outcomes) and g.best_trial == drop["trial"] == seen[6][0]
    never, scale_never, *_ = run_guard(outcomes, min_stand_ups=2, drop_after=0)
    assert "drop best" not in [e for _, e in never]
    n = [e for _, e in never].count("fallback")
    assert n == 8 and scale_never == pytest.approx(0.5 ** n)


def test_a_best_that_stands_again_when_restored_is_kept():
    """A transferred session's pattern: a best of 5 in 5, and after each fallback the restored
    weights stand 4 of 5: more than the margin below, so a fallback each time, never a drop."""
    outcomes = [True] * 5 + ([True, False, True, True, True] * 8)
    seen, scale, g, *_ = run_guard(outcomes)
    events = [e for _, e in seen]
    assert events.count("fallback") >= 4 and "drop best" not in events and g.luckless == 0
    assert scale == pytest.approx(g.noise_scale) and scale < 0.1


def test_a_guard_needing_more_stand_ups_than_its_window_is_refused_at_load(tmp_path):
    path = tmp_path / "daemon.toml"
    path.write_text("[learning]\nguard_window = 4\nguard_min_stand_ups = 5\n")
    with pytest.raises(ConfigError) as e:
        load_daemon_config(str(path))
    assert str(path) in str(e.value) and "guard_min_stand_ups" in str(e.value)


@pytest.mark.parametrize("bad", [dict(window=0), dict(margin=1.5), dict(shrink=-0.1), dict(min_stand_ups=5),
                                 dict(drop_after=-1)])
def test_a_guard_with_impossible_settings_is_refused(bad):
    with pytest.raises(ValueError, match="SessionGuard"):
        SessionGuard(**({"window": 4, "margin": 0.2, "shrink": 0.5} | bad))


@pytest.mark.timeout(600)
def test_a_session_whose_learner_degrades_returns_to_its_best_weights(hil, tmp_path):
    """The bundled weights in a learning session on the simulated robot through the bus; after
    the 5th trial their final module's linear term (4.41) flips sign, as a runaway learning step
    would leave it. The guard falls back to the weights the session started with and the trials
    after it stand again; its decisions reach the session's listeners (the Zenoh `trial` stream
    and the Rerun recording's events) in the rows."""
    spine, sim = hil()
    run_ticks(spine, 200, until=lambda s: s.state is State.IDLE)
    store = LearnerStore(default_path("robot.toml"))
    store.load(default_path("demo-weights.npz"), spine.controller)
    source = actor_weights(store.controller.agent)
    cfg = LearningConfig(sessions_dir=str(tmp_path / "sessions"), sigma1=0.0, sigma2=0.0, m1=0, m2=1,
                         stop_after_successes=0, guard_window=4, guard_margin=0.25, guard_shrink=0.5,
                         **QUICK_RESET)
    session = LearningSession(prepare_session(store, cfg), store, cfg, trials=12)
    runner = SessionRunner(spine)
    spine.on_tick.append(runner.on_tick)
    published, at_fallback = [], []

    def listen(row):                      # on the control thread, between trials
        published.append(row)
        if row.get("guard", {}).get("event") == "fallback":
            at_fallback.append(actor_weights(store.controller.agent))
        if row["trial"] == 5:
            for m in store.controller.agent.modules.values():
                m.ac.linear *= -1.0
    runner.listeners.append(listen)
    request(spine, spine.arm)
    request(spine, lambda: (session.begin(spine.controller, spine.k, spine.last.readings.t), runner.start(session)))
    run_ticks(spine, 3_000_000, until=lambda s: runner.session is None)
    assert runner.session is None and session.writer.join(10.0) and not session.writer.errors
    rows = [json.loads(line) for line in (session.directory / "trials.jsonl").read_text().splitlines()]
    outcomes = "".join("S" if r["outcome"] == "stood" else "-" for r in rows)
    events = [(r["trial"], r["guard"]["event"]) for r in rows if "guard" in r]
    print(outcomes, events)
    assert len(rows) == 12 and outcomes[:5] == "SSSSS" and events[0] == (4, "start rate")
    [(k, _)] = [e for e in events if e[1] == "fallback"]
    fallback = rows[k - 1]["guard"]
    assert fallback["rate"] < 0.75 and fallback["best_rate"] == 1.0 and fallback["best_trial"] == 0
    assert at_fallback and all(np.array_equal(at_fallback[0][n], source[n]) for n in source)
    assert outcomes[k:].count("S") >= len(outcomes[k:]) - 1            # the restored weights stand again
    assert [r.get("guard") for r in published[:12]] == [r.get("guard") for r in rows]
    assert session.describe()["guard"]["fallbacks"] == 1
    # resumed, the guard goes on as it was: the fallback counted, the start's rate and weights best
    again = LearningSession(prepare_session(store, cfg, resume=str(session.directory)), store, cfg, trials=13)
    request(spine, lambda: again.begin(spine.controller, spine.k, spine.last.readings.t))
    g = again.guard
    assert (g.fallbacks, g.best_rate, g.best_trial) == (1, 1.0, 0)
    best = {k: v for k, v in g.best[1].items() if k.endswith(("_weights", "_linear"))}
    assert all(np.array_equal(best[n], source[n]) for n in source)
    request(spine, lambda: again.close(spine.last, "stopped", "the test is over"))
