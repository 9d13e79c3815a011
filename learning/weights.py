"""Weight files: everything needed to resume learning or to run the learned controller.

One `.npz` file (numpy's zip of arrays, read with allow_pickle=False) holding the agent's
arrays (`learning.hierarchy.agent_state`) and one more, `__meta__`, a UTF-8 JSON header:

    format            "standup-weights"
    version           FORMAT_VERSION
    robot_fingerprint sha256 of the robot model the weights were learned on (the caller's
                      choice of bytes: the URDF and robot.toml), so weights of another robot
                      are refused
    params            the agent's parameters (HRLParams as a dict)
    params_fingerprint sha256 of `params`
    checksum          sha256 over every array's name, dtype, shape and bytes
    agent             the agent's counters and random state
    extra             free-form (the trainer's seed, best trial, ...)

Saving is atomic (temp file in the same folder, fsync, rename): an interrupted save leaves the
previous file intact. Loading checks, in order, that the file is a readable zip, the format and
version, the checksum, then the fingerprints, and refuses with `WeightsError` saying which, before
anything is built.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from standup.learning.actor_critic import ActorCriticParams
from standup.learning.hierarchy import HierarchicalAgent, HRLParams, agent_state, restore_agent
from standup.learning.noise import NoiseSchedule
from standup.learning.qlambda import QLambdaParams
from standup.learning.robust_lower import RobustLowerParams

FORMAT = "standup-weights"
FORMAT_VERSION = 1


class WeightsError(ValueError):
    """A weights file that cannot be used; the message says which file and why."""


def fingerprint_bytes(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(hashlib.sha256(p).digest())
    return h.hexdigest()


def robot_fingerprint(*files: str | Path) -> str:
    """sha256 of the robot model files (the URDF and robot.toml, say)."""
    return fingerprint_bytes(*(Path(f).read_bytes() for f in files))


def params_to_dict(params: HRLParams) -> dict[str, Any]:
    d = json.loads(json.dumps(dataclasses.asdict(params)))
    if d["lower"] == "plain":
        # the plain lower level's files as before the robust one (sec. 5.5) existed: same
        # header, same params fingerprint, so they resume and load as they did
        del d["lower"], d["robust"]
    # likewise the linear term's options of chapter 4 at the values files had before them
    for key, default in (("linear_score", "upper"), ("linear_explore", "every"), ("linear_pd_deg", [0.0, 0.0]),
                         ("final_linear_sigma", [0.0, 0.0])):
        if d[key] == default:
            del d[key]
    return d


def params_from_dict(d: dict[str, Any]) -> HRLParams:
    d = dict(d)
    d["qlambda"] = QLambdaParams(**d["qlambda"])
    d["actor_critic"] = ActorCriticParams(**d["actor_critic"])
    d["noise"] = NoiseSchedule(**d["noise"])
    if "robust" in d:
        d["robust"] = RobustLowerParams(**d["robust"])
    for k in ("grid_lo_deg", "grid_hi_deg", "grid_step_deg", "linear_pd_deg", "final_linear_sigma"):
        if k in d:
            d[k] = tuple(d[k])
    d["route_deg"] = tuple(tuple(r) for r in d.get("route_deg", ()))
    return HRLParams(**d)


def state_checksum(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over every array's name, dtype, shape and bytes (the header's `checksum`)."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_weights(path: str | Path, agent: HierarchicalAgent, robot_fp: str,
                 extra: dict[str, Any] | None = None) -> Path:
    """Write the agent atomically to `path`."""
    meta_agent, arrays = agent_state(agent)
    return save_state(path, agent.params, meta_agent, arrays, robot_fp, extra)


def save_state(path: str | Path, params: HRLParams, meta_agent: dict, arrays: dict[str, np.ndarray],
               robot_fp: str, extra: dict[str, Any] | None = None) -> Path:
    """Write an agent's state taken earlier with `agent_state` atomically to `path`: a copy
    taken on one thread (the daemon's control thread, between trials) is written on another."""
    path = Path(path)
    pd = params_to_dict(params)
    meta = {
        "format": FORMAT, "version": FORMAT_VERSION, "robot_fingerprint": robot_fp,
        "params": pd, "params_fingerprint": fingerprint_bytes(json.dumps(pd, sort_keys=True).encode()),
        "checksum": state_checksum(arrays), "agent": meta_agent, "extra": extra or {},
    }
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    write_atomic(path, buf.getvalue())
    return path


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so that a reader sees the old file or the new one, never part:
    a temp file in the same folder, fsync, rename, fsync of the folder. A write killed midway
    leaves only a `.<name>.*.tmp` file beside the old one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_weights(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of a weights file, checked for format, version and checksum."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise WeightsError(f"{path}: no such file") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as e:
        raise WeightsError(f"{path}: not a readable weights file (truncated or corrupt: {e})") from None
    raw = arrays.pop("__meta__", None)
    if raw is None:
        raise WeightsError(f"{path}: not a weights file (no header)")
    try:
        meta = json.loads(raw.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise WeightsError(f"{path}: corrupt header ({e})") from None
    if meta.get("format") != FORMAT:
        raise WeightsError(f"{path}: not a weights file (format {meta.get('format')!r})")
    if meta.get("version") != FORMAT_VERSION:
        raise WeightsError(f"{path}: format version {meta.get('version')} is not supported "
                           f"(this program reads version {FORMAT_VERSION})")
    if state_checksum(arrays) != meta.get("checksum"):
        raise WeightsError(f"{path}: bad checksum: the arrays do not match the header (corrupt file)")
    return meta, arrays


def load_weights(path: str | Path, robot_fp: str, params: HRLParams | None = None) -> tuple[HierarchicalAgent, dict]:
    """The agent stored in `path`. Refused (WeightsError) when the file is corrupt, of another
    format version, learned on another robot model (`robot_fp`), or, if `params` is given,
    made with other agent parameters."""
    meta, arrays = read_weights(path)
    if meta.get("robot_fingerprint") != robot_fp:
        raise WeightsError(f"{path}: learned on another robot model (fingerprint "
                           f"{str(meta.get('robot_fingerprint'))[:12]}..., this robot {robot_fp[:12]}...)")
    stored = params_from_dict(meta["params"])
    if params is not None and params_to_dict(params) != meta["params"]:
        raise WeightsError(f"{path}: made with other agent parameters (params fingerprint "
                           f"{meta['params_fingerprint'][:12]}...)")
    try:
        agent = restore_agent(stored, meta["agent"], arrays)
    except (KeyError, ValueError) as e:
        raise WeightsError(f"{path}: inconsistent contents ({e})") from None
    return agent, meta
