"""`standup view`: recordings (.rrd) in the Rerun viewer, native or served to a browser.

Which recordings: the files named, else the newest .rrd in the folders recordings land in: the
demo's default `--out` (runs/demo/) and the daemon config's `[telemetry] dir` (runs/ in the
bundled daemon.toml), both relative to the working directory like the commands that write them.

With a display (DISPLAY or WAYLAND_DISPLAY) and no --web, the native viewer opens them. Without
one, `rerun --serve-web` serves the web viewer over HTTP (--web-port) and the recordings over
gRPC (--data-port) on --bind, 127.0.0.1 unless told otherwise. Rerun's Python API of the
installed version (rerun-sdk 0.41: `serve_web_viewer(web_port=...)`, `serve_grpc(grpc_port=...)`)
takes no bind address and listens on every interface; its CLI's `--bind` covers both servers.
Once both ports answer, one line says which recordings are served and the URL to open; Rerun's
own INFO lines (another URL among them) are left out unless RUST_LOG asks for them.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

from standup.daemon.cli import common

DEMO_OUT = "runs/demo"          # standup demo's default --out


def bind_address(text: str) -> str:
    """An argparse type: an IPv4 or IPv6 address to listen on."""
    try:
        return str(ipaddress.ip_address(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an IP address to listen on (127.0.0.1: this machine "
                                         f"only; 0.0.0.0: every interface), got {text!r}") from None


def recording_folders(config: str | None) -> list[Path]:
    """Where recordings land: the demo's default --out, and [telemetry] dir of `config` (None:
    the bundled daemon.toml). Raises ConfigError for a bad config."""
    from standup.daemon.runtime.config import load_daemon_config
    cfg, _ = load_daemon_config(config)
    folders = [Path(DEMO_OUT), Path(cfg.telemetry.dir)]
    return [f for i, f in enumerate(folders) if f not in folders[:i]]


def newest_recording(folders: list[Path]) -> Path | None:
    """The newest .rrd (by modification time) directly in any of `folders`, or None."""
    found = [p for f in folders if f.is_dir() for p in f.glob("*.rrd") if p.is_file()]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def rerun_binary() -> str:
    """The Rerun CLI itself. The `rerun` script beside Python runs it as a child process of its
    own, which a signal to the script does not reach: stopping the script would leave the
    servers running."""
    try:
        import rerun_cli
        exe = os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
        if os.path.isfile(exe):
            return exe
    except ImportError:
        pass
    return shutil.which("rerun") or os.path.join(os.path.dirname(sys.executable), "rerun")


def _in_use(bind: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        # as a server binds: a port in TIME_WAIT from the last viewer is free, a listener is not
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind, port))
            return False
        except OSError:
            return True


def _answers(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


def url_host(bind: str) -> str:
    """The host name a browser uses for servers listening on `bind`."""
    ip = ipaddress.ip_address(bind)
    if ip.is_loopback:
        return "localhost"
    if ip.is_unspecified:                     # every interface: this machine's name
        return socket.gethostname()
    return f"[{bind}]" if ip.version == 6 else bind


def viewer_url(bind: str, web_port: int, data_port: int) -> str:
    host = url_host(bind)
    data = f"rerun+http://{host}:{data_port}/proxy"
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(data, safe='')}"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="open recordings in the Rerun viewer (or serve them to a browser)",
                       description="Open .rrd recordings in the Rerun viewer. With no file: the newest .rrd in "
                                   f"{DEMO_OUT}/ (standup demo's default --out) or in the daemon config's "
                                   "[telemetry] dir (runs/ with the bundled daemon.toml), relative to the working "
                                   "directory. Without a display, or with --web, serve the web viewer and the "
                                   "recordings instead, on 127.0.0.1 unless --bind says otherwise, and print the "
                                   "URL to open in a browser.")
    p.add_argument("recordings", nargs="*", help=f".rrd files (default: the newest in {DEMO_OUT}/ or the "
                                                 "[telemetry] dir)")
    p.add_argument("--config", help="daemon.toml whose [telemetry] dir is searched (default: the bundled one)")
    p.add_argument("--web", action="store_true", help="serve the web viewer (headless machines)")
    p.add_argument("--bind", type=bind_address, default="127.0.0.1", metavar="ADDR",
                   help="address the web viewer and the data server listen on (default: %(default)s, this "
                        "machine only; 0.0.0.0: every interface)")
    p.add_argument("--web-port", type=common.port, default=9090, help="the web viewer's HTTP port (default: %(default)s)")
    p.add_argument("--data-port", type=common.port, default=9876,
                   help="the data server's (gRPC) port (default: %(default)s)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    files = [Path(f) for f in args.recordings]
    if not files:
        folders = recording_folders(args.config)
        newest = newest_recording(folders)
        if newest is None:
            where = " or ".join(f"{f}/" for f in folders)
            print(f"standup view: no recording given, and no .rrd in {where} (run `standup demo` first, "
                  f"or name the files)", file=sys.stderr)
            return 2
        files = [newest]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        print(f"standup view: {', '.join(missing)}: no such file", file=sys.stderr)
        return 2
    exe = rerun_binary()
    if not args.web and (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        # the native viewer's own server (for SDKs to stream to) listens on --bind too
        os.execv(exe, [exe, "--bind", args.bind, "--port", str(args.data_port), *map(str, files)])
    return serve(exe, [str(f) for f in files], args.bind, args.web_port, args.data_port)


def serve(exe: str, files: list[str], bind: str, web_port: int, data_port: int) -> int:
    """Run `rerun --serve-web` on `bind` until it ends or this process is stopped."""
    for flag, port in (("--web-port", web_port), ("--data-port", data_port)):
        if _in_use(bind, port):
            print(f"standup view: {flag} {port}: {bind}:{port} is in use (another viewer?); "
                  f"choose another port with {flag}", file=sys.stderr)
            return 2
    url = viewer_url(bind, web_port, data_port)
    cmd = [exe, "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port), "--port", str(data_port)]
    if not ipaddress.ip_address(bind).is_loopback:
        # the web viewer's page asks the data server from its own origin, which Rerun allows
        # for localhost only unless told
        cmd += ["--cors-allow-origin", url.split("/?", 1)[0]]
    env = {"RUST_LOG": "warn", **os.environ}
    proc = subprocess.Popen([*cmd, *files], env=env)

    stopped = []

    def stop(_signum, _frame):
        stopped.append(True)
        proc.terminate()
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        probe = "127.0.0.1" if bind == "0.0.0.0" else "::1" if bind == "::" else bind
        while not (_answers(probe, web_port) and _answers(probe, data_port)):
            if proc.poll() is not None:
                print(f"standup view: the Rerun server stopped (exit code {proc.returncode}) before it "
                      f"served; its messages are above", file=sys.stderr)
                return 1
            time.sleep(0.1)
        print(f"standup view: serving {', '.join(files)}; open {url} in a browser (Ctrl-C stops)", flush=True)
        code = proc.wait()
        return 0 if stopped else code
    except KeyboardInterrupt:            # Ctrl-C reached Rerun too (one process group)
        proc.terminate()
        proc.wait()
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        if proc.poll() is None:
            proc.terminate()
            proc.wait()
