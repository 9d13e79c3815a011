"""Progress of a training run that a person can read: on a terminal, one live line per seed
(trials, stand-ups, the target stand-up's trial) and one for the whole run with its ETA
(tqdm); in a log (not a terminal), a plain line for each seed's start, resume, restart and end,
and one for the whole run every `every_s` seconds. Figures are words when there is no number
yet ("no stand-up yet"), never None.

It consumes the reports of `traincmd.run_seed` (through `pool.run_jobs`): {"event": "start",
...}, {"event": "trial", ...}, {"event": "end", ...}, and the pool's {"event": "restart", ...}.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Hashable, TextIO

#: More jobs than this get the run's line only on a terminal: a screen of bars is not read.
MAX_BARS = 8


def ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def duration(s: float) -> str:
    """`s` seconds as a person says it: 45 s, 12 min, 2.5 h."""
    if s < 90:
        return f"{s:.0f} s"
    if s < 90 * 60:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def standups(successes: int, target: int, hit: int | None) -> str:
    """A run's stand-ups in words: 'no stand-up yet', '4 stand-ups', '12 stand-ups, the 10th
    at trial 240'."""
    if not successes:
        return "no stand-up yet"
    text = f"{successes} stand-up{'s' if successes != 1 else ''}"
    return text + (f", the {ordinal(target)} at trial {hit}" if hit is not None else "")


class Progress:
    """The `on_report` of `pool.run_jobs` for training jobs; `labels` names each job ("seed 3"),
    `totals` its trials to run, `target` the stand-up a run is measured to."""

    def __init__(self, labels: dict[Hashable, str], totals: dict[Hashable, int], target: int,
                 stream: TextIO | None = None, every_s: float = 30.0) -> None:
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.labels, self.totals, self.target = labels, totals, target
        self.every_s = every_s
        self.state = {k: {"trials": 0, "successes": 0, "hit": None, "end": False} for k in labels}
        self.start_trials: dict[Hashable, int] = {}
        self.t0 = time.monotonic()
        self.last_line = self.t0
        self.bars: dict[Hashable, Any] = {}
        self.total_bar = None
        if self.tty:
            from tqdm import tqdm

            kw = {"file": self.stream, "dynamic_ncols": True, "leave": True}
            if len(labels) <= MAX_BARS:
                for i, (k, label) in enumerate(labels.items()):
                    self.bars[k] = tqdm(total=totals[k], desc=f"{label:>9}", unit="trial", position=i,
                                        bar_format="{desc} {bar:20} {n_fmt}/{total_fmt} trials{postfix}", **kw)
            self.total_bar = tqdm(total=sum(totals.values()), desc=f"{'all':>9}", unit="trial",
                                  position=len(self.bars),
                                  bar_format="{desc} {bar:20} {n_fmt}/{total_fmt} trials{postfix}", **kw)

    def say(self, text: str) -> None:
        """A line of its own (above the live lines on a terminal)."""
        if self.tty:
            from tqdm import tqdm
            tqdm.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def __call__(self, key: Hashable, msg: dict[str, Any]) -> None:
        s, label, event = self.state[key], self.labels[key], msg.get("event")
        if event == "restart":
            self.say(f"{label}: its worker died (exit code {msg['exitcode']}); starting it again "
                     f"(attempt {msg['attempt']}), from its last checkpoint")
            return
        if event == "start":
            self.start_trials.setdefault(key, msg["trials"])
            where = f" on {msg['host']} (pid {msg['pid']})" if "host" in msg else ""
            if msg["from"] == "checkpoint":
                left = self.totals[key] - msg["trials"]
                self.say(f"{label}: resuming from its checkpoint at trial {msg['trials']} "
                         f"({standups(msg['successes'], self.target, msg.get('hit'))}), {msg['checkpoint']}{where}"
                         + (f"; {left} trials to go" if left > 0 else
                            f"; nothing left to run (the run asks for {self.totals[key]} trials)"))
            else:
                self.say(f"{label}: {'from ' + msg['weights'] if msg['from'] == 'weights' else 'new run'}, "
                         f"{self.totals[key]} trials{where}")
        s.update(trials=msg.get("trials", s["trials"]), successes=msg.get("successes", s["successes"]),
                 hit=msg.get("hit", s["hit"]))
        if event == "end":
            s["end"] = True
            self.say(f"{label}: finished: {s['trials']} trials, {standups(s['successes'], self.target, s['hit'])}")
        self._show(key)

    def eta(self) -> str:
        """The run's remaining time at this run's pace so far (trials resumed from a checkpoint
        are not this run's pace)."""
        done = sum(s["trials"] - self.start_trials.get(k, s["trials"]) for k, s in self.state.items())
        left = sum(0 if s["end"] else max(0, self.totals[k] - s["trials"]) for k, s in self.state.items())
        if not left:
            return "0 s"
        if done <= 0:
            return "after the first trials"
        return duration(left * (time.monotonic() - self.t0) / done)

    def figures(self) -> str:
        """Stand-ups, runs finished and the ETA of the whole run."""
        ups = sum(s["successes"] for s in self.state.values())
        ended = sum(s["end"] for s in self.state.values())
        return (f"{ups if ups else 'no'} stand-up{'s' if ups != 1 else ''}, {ended}/{len(self.state)} "
                f"runs finished, ETA {self.eta()}")

    def line(self) -> str:
        """The whole run in one plain line."""
        n = sum(s["trials"] for s in self.state.values())
        return f"[{duration(time.monotonic() - self.t0)}] {n}/{sum(self.totals.values())} trials, {self.figures()}"

    def _show(self, key: Hashable) -> None:
        s = self.state[key]
        if self.tty:
            bar = self.bars.get(key)
            if bar is not None:
                bar.n = s["trials"]
                bar.set_postfix_str(standups(s["successes"], self.target, s["hit"]), refresh=False)
                bar.refresh()
            assert self.total_bar is not None
            self.total_bar.n = sum(x["trials"] for x in self.state.values())
            # the line's own ETA, not tqdm's: trials resumed from checkpoints are not this run's pace
            self.total_bar.set_postfix_str(self.figures(), refresh=False)
            self.total_bar.refresh()
            return
        now = time.monotonic()
        if now - self.last_line >= self.every_s:
            self.last_line = now
            self.say(self.line())

    def close(self) -> None:
        for bar in [*self.bars.values(), self.total_bar]:
            if bar is not None:
                bar.close()
