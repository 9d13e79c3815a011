"""`standup ctl`: the command line of the Zenoh client of a running daemon (daemon/remote/client.py;
daemon/remote/REMOTE.md has the key space): its flags, the payloads made from them, the output.

Output is for people by default and JSON with --json (one object per reply, one per line for
`watch`). Exit codes: 0 the daemon said ok, 1 it refused (the error is printed), 3 no reply
(daemon not running, not reachable, or the access-control rules drop this client's query).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from standup.daemon.remote.client import NoReply, await_calibration, call, client_config

if TYPE_CHECKING:
    import zenoh

EXIT_OK, EXIT_REFUSED, EXIT_NO_REPLY = 0, 1, 3


# ---------------------------------------------------------------------- payloads from flags
def parse_sequence(text: str) -> list[list[float]]:
    """'hip,knee;hip,knee' in deg -> [[hip, knee], ...]."""
    out = []
    for part in text.split(";"):
        try:
            hip, knee = (float(v) for v in part.split(","))
        except ValueError:
            raise ValueError(f"--sequence: {part!r} is not 'hip,knee' in deg") from None
        out.append([hip, knee])
    return out


def default_sequence() -> list[list[float]]:
    from standup.daemon.controllers.base import DEFAULT_SEQUENCE_DEG
    return [list(p) for p in DEFAULT_SEQUENCE_DEG]


def payload_of(args: argparse.Namespace) -> str | dict[str, Any] | None:
    c = args.ctl
    if c == "send":
        return args.payload
    if c == "start" and (args.learning or args.resume):
        p = {"learning": True} if args.learning else {}
        if args.resume:
            p["resume"] = args.resume if args.resume == "latest" else os.path.abspath(args.resume)
        if args.trials is not None:
            p["trials"] = args.trials
        return p
    if c == "start":
        p: dict[str, Any] = {"sequence_deg": parse_sequence(args.sequence) if args.sequence else default_sequence()}
        for flag, key in (("reach_deg", "reach_deg"), ("time_limit", "time_limit"), ("final_time", "final_time")):
            if getattr(args, flag) is not None:
                p[key] = getattr(args, flag)
        return p
    if c == "estop":
        return {"reason": args.reason} if args.reason else None
    if c == "controller":
        p = {"name": args.name}
        if args.b is not None:
            p["b"] = args.b
        if args.hip_deg is not None:
            p["hip_deg"] = args.hip_deg
        if args.knee_deg is not None:
            p["knee_deg"] = args.knee_deg
        if args.sequence:
            p["sequence_deg"] = parse_sequence(args.sequence)
        return p
    if c in ("load", "save"):
        return {"name": args.name}
    if c == "params":
        p = {k: getattr(args, k) for k in ("torque_limit", "soft_limit_deg", "hard_limit_deg", "stale_ticks")
             if getattr(args, k) is not None}
        if not p:
            raise ValueError("params: give at least one of --torque-limit, --soft-limit-deg, --hard-limit-deg, "
                             "--stale-ticks")
        return p
    return None


# ---------------------------------------------------------------------- output for people
def _deg(v: Any) -> str:
    return "-" if v is None else f"{v:7.1f}"


def format_status(s: dict[str, Any]) -> str:
    ctrl = s.get("controller") or {}
    lines = [f"robot {s.get('robot_id')}: {s.get('state')}" + (f"  fault: {s['fault']}" if s.get("fault") else ""),
             f"  controller  {ctrl.get('name')}  tick {s.get('tick')}"]
    if s.get("session"):
        lines.append(f"  session     {s['session'].get('name')}")
    e = s.get("estimate_deg")
    if e:
        lines.append("  angles deg  pitch {} hip {} knee {}".format(_deg(e["pitch"]), _deg(e["hip"]), _deg(e["knee"])))
    c = s.get("command")
    if c:
        lines.append(f"  torque N m  hip {c['tau_hip']:6.2f} knee {c['tau_knee']:6.2f}  enable {c['enable']}")
    t = s.get("timing") or {}
    if "lateness_p99_us" in t:
        lines.append(f"  loop        lateness median {t['lateness_median_us']:.1f} us, p99 {t['lateness_p99_us']:.1f} us, "
                     f"overruns {int(t.get('overruns', 0))}")
    cal = s.get("calibration")
    if cal:
        lines.append(f"  calibration {format_calibration(cal)}")
    tel = s.get("telemetry")
    if tel:
        lines.append(f"  telemetry   {tel.get('path')}  rows {tel.get('recorded')}  dropped {tel.get('dropped')}"
                     + (f"  viewer {tel['viewer']}" if tel.get("viewer") else ""))
    lines.append(f"  trials      {s.get('trials', 0)}")
    return "\n".join(lines)


def format_calibration(cal: dict[str, Any]) -> str:
    """status's "calibration" in one line: what is in force, and the last run's outcome."""
    text = cal.get("state", "?")
    if cal.get("state") == "calibrated":
        text += (f" ({cal.get('time')}): offsets hip {cal['hip_offset_deg']:+.2f} knee {cal['knee_offset_deg']:+.2f} "
                 f"deg, pitch bias {cal['pitch_bias_deg']:+.2f} deg")
    last = cal.get("last")
    if last:
        text += f"; last run {last.get('run')}: {last.get('outcome')}" + (f" ({last['reason']})" if last.get("reason") else "")
    return text


def format_reply(name: str, r: dict[str, Any]) -> str:
    if not r.get("ok"):
        return f"{name}: refused: {r.get('error')}"
    if name == "status":
        return format_status(r["status"])
    rest = {k: v for k, v in r.items() if k not in ("ok", "command")}
    return f"{name}: ok" + "".join(f"\n  {k}: {json.dumps(v)}" for k, v in rest.items())


def format_state(m: dict[str, Any]) -> str:
    d = (lambda v: "   -  " if v is None else f"{math.degrees(v):6.1f}")
    return (f"t {m['t']:9.3f} s  {m['state']:<9} {m['controller']:<16} pitch {d(m['pitch'])} hip {d(m['hip'])} "
            f"knee {d(m['knee'])} deg  tau {m['tau_hip']:6.2f} {m['tau_knee']:6.2f} N m")


# ---------------------------------------------------------------------- the commands
def watch(session: zenoh.Session, args: argparse.Namespace) -> int:
    """Live state in place (or JSON lines) until --count messages, --duration s, or Ctrl-C."""
    sub = session.declare_subscriber(f"standup/{args.robot_id}/state")
    n = 0
    t_end = time.monotonic() + args.duration if args.duration else math.inf
    tty = sys.stdout.isatty() and not args.json
    try:
        while time.monotonic() < t_end and (not args.count or n < args.count):
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            m = json.loads(sample.payload.to_string())
            n += 1
            if args.json:
                print(json.dumps(m), flush=True)
            elif tty:
                print("\r\033[K" + format_state(m), end="", flush=True)
            else:
                print(format_state(m), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        if tty:
            print()
    if n == 0:
        print(f"watch: no state from standup/{args.robot_id}/state", file=sys.stderr)
        return EXIT_NO_REPLY
    return EXIT_OK


def main(args: argparse.Namespace) -> int:
    if not args.connect or not args.robot_id:
        from standup.daemon.runtime.config import load_daemon_config
        cfg, _ = load_daemon_config(args.config)
        args.robot_id = args.robot_id or cfg.robot_id
        args.connect = args.connect or [f"tcp/127.0.0.1:{cfg.zenoh.port or 7447}"]
    password = None
    if args.password_file:
        password = Path(args.password_file).read_text().strip()
    payload = payload_of(args)
    name = args.name if args.ctl == "send" else args.ctl
    # `status --wait S`: a script that has just started the daemon asks until it answers (its
    # Zenoh listener comes up some seconds after the start). Only status is asked again: a
    # command whose reply was lost may have been carried out.
    deadline = time.monotonic() + (args.wait if args.ctl == "status" else 0.0)
    while True:
        retry = time.monotonic() < deadline
        code = ask(args, name, payload, password, report=not retry)
        if code != EXIT_NO_REPLY or not retry:
            return code
        time.sleep(0.5)


def ask(args: argparse.Namespace, name: str, payload: str | dict[str, Any] | None, password: str | None,
        report: bool = True) -> int:
    """One session, one command (or `watch`); prints the reply. `report`: print a missing
    daemon or reply too (False while `status --wait` will ask again)."""
    import zenoh

    def no_reply(msg: str) -> int:
        if report and args.json:
            print(json.dumps({"ok": False, "error": msg, "no_reply": True}))
        elif report:
            print(f"standup ctl {name}: {msg}", file=sys.stderr)
        return EXIT_NO_REPLY
    try:
        session = zenoh.open(client_config(args.connect, args.zenoh_config, args.user, password))
    except zenoh.ZError as e:
        return no_reply(f"cannot connect to {', '.join(args.connect)} (daemon not running, or the credentials "
                        f"were refused): {str(e).split('  at ')[0]}")
    try:
        if args.ctl == "watch":
            return watch(session, args)
        try:
            reply = call(session, args.robot_id, name, payload, timeout=args.timeout)
        except NoReply as e:
            return no_reply(str(e))
        print(json.dumps(reply) if args.json else format_reply(name, reply), flush=True)
        if args.ctl == "calibrate" and reply.get("ok") and args.wait > 0:
            try:
                cal = await_calibration(session, args.robot_id, reply["run"], args.wait, timeout=args.timeout)
            except (NoReply, TimeoutError) as e:
                return no_reply(str(e))
            stored = cal["last"]["outcome"] == "stored"
            print(json.dumps({"ok": stored, "calibration": cal}) if args.json
                  else f"calibration: {format_calibration(cal)}")
            return EXIT_OK if stored else EXIT_REFUSED
        return EXIT_OK if reply.get("ok") else EXIT_REFUSED
    finally:
        session.close()


def add_parser(sub: argparse._SubParsersAction) -> None:
    """`standup ctl ...` and its commands (each with --help)."""
    from standup.daemon.controllers import registry  # the names ctl offers are the daemon's

    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("connection and output")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="daemon's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (default: from the daemon config's [zenoh] port)")
    g.add_argument("--robot-id", help="the daemon's robot_id (default: from the daemon config)")
    g.add_argument("--config", help="daemon.toml to take the defaults from (default: the bundled one)")
    g.add_argument("--zenoh-config", help="a Zenoh JSON5 config for this client (TLS, ...)")
    g.add_argument("--user", help="Zenoh user name (access control with usrpwd authentication)")
    g.add_argument("--password-file", help="file holding the Zenoh password")
    g.add_argument("--timeout", type=float, default=5.0, help="s to wait for a reply (default: %(default)s)")
    g.add_argument("--json", action="store_true", help="print the reply as JSON (for scripts)")

    p = sub.add_parser("ctl", help="command a running daemon over Zenoh (status, start, stop, estop, ...)",
                       description="Send a command to a running standup daemon over Zenoh and print its reply. "
                                   "Exit status: 0 ok, 1 refused, 3 no reply.")
    cmds = p.add_subparsers(dest="ctl", required=True, metavar="COMMAND")

    def add(name: str, help: str) -> argparse.ArgumentParser:
        return cmds.add_parser(name, help=help, description=help, parents=[common])

    s = add("status", "the daemon's state, controller, estimate, loop timing and telemetry")
    s.add_argument("--wait", type=float, default=0.0, metavar="S",
                   help="ask again until the daemon answers, for up to S s (a daemon just started; "
                        "default: %(default)s, ask once)")
    s = add("start", "start a trial: a posture sequence held by the PD servo (ARMED -> RUNNING), or with "
                     "--learning / --resume a learning session (ARMED -> RESETTING)")
    s.add_argument("--learning", action="store_true", help="a learning session on the loaded learner")
    s.add_argument("--resume", metavar="DIR", help='resume a learning session: its directory, or "latest"')
    s.add_argument("--trials", type=int, help="learning: trials in this session (default: [learning] trials)")
    s.add_argument("--sequence", help='sub-goals "hip,knee;hip,knee;..." in deg (default: props on the head, crouches, upright)')
    s.add_argument("--reach-deg", type=float, help="a sub-goal is reached within this distance (deg)")
    s.add_argument("--time-limit", type=float, help="s per sub-goal")
    s.add_argument("--final-time", type=float, help="s to hold the last sub-goal before the trial ends")
    add("stop", "end the running session or trial (-> ARMED)")
    add("arm", "IDLE -> ARMED: motors on with the active controller")
    add("disarm", "ARMED -> IDLE: motors off")
    s = add("estop", "emergency stop: zero torque from the next tick, latched (FAULT until reset)")
    s.add_argument("--reason", help="recorded as the fault reason")
    add("reset", "clear a fault whose cause is gone (FAULT -> IDLE)")
    s = add("controller", "switch the controller (IDLE or ARMED)")
    s.add_argument("name", choices=registry.NAMES)
    s.add_argument("--b", type=float, help="damping: gain in N m s/rad")
    s.add_argument("--hip-deg", type=float, help="pd_hold: hip posture (deg)")
    s.add_argument("--knee-deg", type=float, help="pd_hold: knee posture (deg)")
    s.add_argument("--sequence", help='posture_sequence: "hip,knee;..." in deg')
    s = add("load", "load learner weights from a file in the daemon's [learning] weights_dir")
    s.add_argument("name", help="file name, e.g. run1.npz (no directory)")
    s = add("save", "save the learner's weights to a file in the daemon's [learning] weights_dir")
    s.add_argument("name", help="file name, e.g. run1.npz (no directory; never replaces a file that "
                                "is not a weights file)")
    s = add("params", "set run-time safety parameters (until the next restart or SIGHUP)")
    s.add_argument("--torque-limit", type=float, help="N m per joint")
    s.add_argument("--soft-limit-deg", type=float)
    s.add_argument("--hard-limit-deg", type=float)
    s.add_argument("--stale-ticks", type=int)
    s = add("calibrate", "measure the encoders' zero offsets (homing against the stops) and the inclinometer's "
                         "bias, from lying at rest (ARMED); stored and applied when plausible")
    s.add_argument("--wait", type=float, default=120.0,
                   help="s to wait for the outcome, then print it (0: return once started; default: %(default)s)")
    s = add("watch", "live state in the terminal, updated in place")
    s.add_argument("--count", type=int, help="stop after this many state messages")
    s.add_argument("--duration", type=float, help="stop after this many seconds")
    s = add("send", "send a raw JSON payload to cmd/<name> (scripts, testing)")
    s.add_argument("name")
    s.add_argument("payload", nargs="?", default=None, help="payload text sent as is")

    def run(args: argparse.Namespace) -> int:
        return main(args)

    p.set_defaults(func=run)
