"""The payload of every remote command (`standup/<robot_id>/cmd/<name>`), as one typed definition.

The msgspec Structs below are the only statement of what a command accepts. The daemon decodes
a query's payload into them (`decode`: strict JSON, unknown keys refused, every type and range
checked, each refusal naming the key at fault); the JSON Schema file that clients in any
language read (daemon/remote/commands.schema.json) and the command table of daemon/remote/REMOTE.md are
written from them by

    python -m standup.daemon.remote.commands            # rewrite both files
    python -m standup.daemon.remote.commands --check    # exit 1 if either is not what it would write

so a payload changes in this file alone, and tests/remote/test_command_schema.py fails while
the published files lag behind. The error messages quote the same JSON Schema the clients see.

This module imports no Zenoh: the e-stop latches before anything here runs (daemon/remote/server.py).
"""

import argparse
import dataclasses
import functools
import json
import re
import sys
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import msgspec
from msgspec import UNSET, Meta, Struct, UnsetType

from standup.daemon.runtime.config import LearningConfig
from standup.daemon.runtime.safety import SafetyConfig
from standup.daemon.runtime.states import State

MAX_PAYLOAD = 64 * 1024   # bytes; no command needs more
MAX_ERROR = 500           # characters of an error reply; a hostile value is not echoed whole
HERE = Path(__file__).parent
SCHEMA_FILE = HERE / "commands.schema.json"
REMOTE_MD = HERE / "REMOTE.md"
TABLE_BEGIN = "<!-- commands table: written by `python -m standup.daemon.remote.commands` from daemon/remote/commands.py -->"
TABLE_END = "<!-- end of the commands table -->"


class CommandError(ValueError):
    """A command refused before it reached the control thread (bad payload, unknown name)."""


def config_bound(cls: type, name: str, description: str, example: bool = False) -> Any:
    """The type of an optional payload key that sets the config field `cls.name`: the field's
    own range (config/loader.py `bounded`), so a value the config would refuse is refused
    at the door and the published schema says so. Absent: UNSET (the value in force)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    lo, hi = f.metadata["lo"], f.metadata["hi"]
    low = {"gt": lo} if f.metadata["lo_open"] else {"ge": lo}
    extra = {"examples": [f.default]} if example else {}
    return Annotated[type(f.default), Meta(**low, le=hi, description=description, **extra)] | UnsetType


# ---------------------------------------------------------------------- the payloads
Deg = Annotated[float, Meta(ge=-150.0, le=150.0)]
Pair = Annotated[tuple[Deg, Deg], Meta(title="a [hip_deg, knee_deg] pair in deg within [-150, 150]")]
SubGoals = Annotated[list[Pair], Meta(min_length=1, max_length=64,
                                      description="posture sub-goals [[hip, knee], ...], reached in order")]
Reach = Annotated[float, Meta(ge=0.1, le=90.0, description="a sub-goal counts as reached within this many deg")]
TimeLimit = Annotated[float, Meta(ge=0.01, le=60.0, description="s allowed per sub-goal")]
Trials = config_bound(LearningConfig, "trials", "trials to run; absent: [learning] trials")
# `$` would let a trailing newline through (Python's re); `(?![\s\S])` is the end in both
# Python's and ECMA-262's dialect.
WeightsName = Annotated[str, Meta(
    pattern=r"^(?!.*\.\.)[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\.npz(?![\s\S])",
    title="a file name like 'run1.npz' (letters, digits, '_', '-', '.'; no directory; ending in .npz)",
    description="a weights file in [learning] weights_dir", examples=["run1.npz"])]


class Payload(Struct, forbid_unknown_fields=True, frozen=True):
    """Strict: a key the command does not know is refused, not ignored (a typo must not pass
    for a default)."""


class NoPayload(Payload):
    """No keys: an empty payload or {}."""


class PostureTrial(Payload):
    """A posture-sequence trial held by the PD servo (daemon/sessions/trials.py): RUNNING until the last
    sub-goal has been held `final_time` s, then ARMED with the previous controller."""

    sequence_deg: SubGoals
    reach_deg: Reach = 10.0
    time_limit: TimeLimit = 1.5
    final_time: Annotated[float, Meta(ge=0.0, le=600.0, description="s the last sub-goal is held")] = 3.0


class NewSession(Payload):
    """A new learning session of the loaded learner (daemon/sessions/session.py)."""

    learning: Literal[True]
    trials: Trials = UNSET


class ResumedSession(Payload):
    """A learning session continued from its newest checkpoint, in its own directory."""

    resume: Annotated[str, Meta(min_length=1, description='a session directory, or "latest"', examples=["latest"])]
    learning: Literal[True] | UnsetType = UNSET
    trials: Trials = UNSET


class Controller(Payload, tag_field="name"):
    """A controller to switch to, named by `name`."""


class ZeroTorque(Controller, tag="zero"):
    """Zero torque, motors enabled."""


class Damping(Controller, tag="damping"):
    """Joint damping."""

    b: Annotated[float, Meta(ge=0.0, le=20.0, description="N m s/rad")] = 0.5


class PDHold(Controller, tag="pd_hold"):
    """The PD servo holding one posture."""

    hip_deg: Annotated[Deg, Meta(description="hip angle held")] = 0.0
    knee_deg: Annotated[Deg, Meta(description="knee angle held")] = 0.0


class PostureSequence(Controller, tag="posture_sequence"):
    """The PD servo through posture sub-goals, the last one held on."""

    sequence_deg: SubGoals
    reach_deg: Reach = 10.0
    time_limit: TimeLimit = 1.5


class Learned(Controller, tag="learned"):
    """The loaded learner (cmd/load), learning as it drives."""


Controllers = Union[ZeroTorque, Damping, PDHold, PostureSequence, Learned]


class Estop(Payload):
    """The e-stop's optional reason; the latch is set before the payload is read."""

    reason: Annotated[str, Meta(min_length=1, description="the fault's reason",
                                examples=["operator stop"])] = "remote e-stop"


class WeightsFile(Payload):
    """A weights file: only names in [learning] weights_dir are read or written."""

    name: WeightsName


TorqueLimit = config_bound(SafetyConfig, "torque_limit", "N m, u_max", example=True)
SoftLimit = config_bound(SafetyConfig, "soft_limit_deg", "deg, below hard_limit_deg", example=True)
HardLimit = config_bound(SafetyConfig, "hard_limit_deg", "deg", example=True)
StaleTicks = config_bound(SafetyConfig, "stale_ticks", "ticks without a valid frame before a trip", example=True)


class SafetyParams(Payload):
    """Run-time safety limits; an absent key keeps the limit in force."""

    torque_limit: TorqueLimit = UNSET
    soft_limit_deg: SoftLimit = UNSET
    hard_limit_deg: HardLimit = UNSET
    stale_ticks: StaleTicks = UNSET


class Accepted(Struct):
    """A command's reply when it was done: the command's name and what it reports."""

    ok: Literal[True]
    command: str


class Refused(Struct, forbid_unknown_fields=True):
    """A command's reply when it was refused: nothing changed; `error` names the payload key or
    the state at fault."""

    ok: Literal[False]
    error: Annotated[str, Meta(min_length=1, max_length=MAX_ERROR + 3)]


# ---------------------------------------------------------------------- the commands
ANY_RUNNING = frozenset(s for s in State if s is not State.SHUTDOWN)


@dataclasses.dataclass(frozen=True)
class Command:
    """A command besides its payload's types: what the schema and the table say of it, and the
    states the daemon allows it in (checked on the control thread, with the change)."""

    help: str
    states: frozenset[State]                   # states the command is allowed in
    reply: str                                 # what a reply holds besides `ok` and `command`
    forms: tuple[Any, ...] = (NoPayload,)      # the payload's type; several: see `form_of`

    def form_of(self, params: dict[str, Any]) -> Any:
        """Which of the forms a payload is: the last whose required keys it has, else the
        first (`start`: {"resume": ...}, {"learning": true}, or a posture trial)."""
        for form in reversed(self.forms[1:]):
            if set(_follow(form_schema(form))["required"]) <= params.keys():
                return form
        return self.forms[0]


COMMANDS: dict[str, Command] = {
    "arm": Command("IDLE -> ARMED (motors on)", frozenset({State.IDLE}), "`state`"),
    "disarm": Command("ARMED -> IDLE (motors off)", frozenset({State.ARMED}), "`state`"),
    "start": Command("start a posture-sequence trial or a learning session (new or resumed)",
                     frozenset({State.ARMED}),
                     "`state` (RUNNING; a learning session: RESETTING), `session`; "
                     "resumed: `resumed` {`checkpoint`, `trials`, `checksum`}",
                     (PostureTrial, NewSession, ResumedSession)),
    "stop": Command("end the session, back to ARMED", frozenset({State.RUNNING, State.RESETTING}),
                    "`result` (posture trial: outcome \"stopped\"; learning: the trial cut short, outcome "
                    "\"aborted\", or the session's counts), `state` ARMED"),
    "estop": Command("zero torque now, latched: FAULT", frozenset(State),
                     "`estop: \"latched\"`, `tick_at_arrival`; `warning` if the payload was ignored", (Estop,)),
    "reset": Command("clear a fault whose cause is gone: FAULT -> IDLE", frozenset({State.FAULT}),
                     "`state` IDLE, or an error naming the cause that persists"),
    "controller": Command("switch controller", frozenset({State.IDLE, State.ARMED}),
                          "`controller` (its description)", (Controllers,)),
    "load": Command("load learner weights from the weights directory", ANY_RUNNING,
                    "`loaded`, `trials`, `successes`, `modules`, `extra`", (WeightsFile,)),
    "save": Command("save learner weights into the weights directory", ANY_RUNNING,
                    "`saved`, `trials`", (WeightsFile,)),
    "params": Command("set run-time safety parameters", ANY_RUNNING,
                      "`safety` (all four, as now in force)", (SafetyParams,)),
    "calibrate": Command("measure the encoders' zero offsets (homing against the stops) and the "
                         "inclinometer's bias, from lying at rest; stored and applied when plausible",
                         frozenset({State.ARMED}),
                         "`state` RUNNING, `run` (its id), `session`; the outcome follows in `status`'s "
                         "`calibration.last` (`outcome` stored, refused or failed, with `run`)"),
}


# ---------------------------------------------------------------------- decoding
def brief(v: Any, n: int = 60) -> str:
    """repr(v) cut to about n characters, for error messages that quote what they refuse."""
    r = repr(v) if not isinstance(v, (list, dict)) or len(v) < 20 else f"<{type(v).__name__} of {len(v)}>"
    return r if len(r) <= n else r[:n] + "..."


def decode(name: str, data: bytes) -> Any:
    """`cmd/<name>`'s payload (bytes; empty is {}) as its Struct; CommandError naming what is
    wrong. Decoded in two steps, JSON to a dict, then the dict to the Struct, so that a
    refusal can quote the value it refuses and `start` can pick its form by its keys."""
    cmd = COMMANDS.get(name)
    if cmd is None:
        raise CommandError(f"unknown command {name!r:.80} (known: {', '.join(COMMANDS)})")
    if len(data) > MAX_PAYLOAD:
        raise CommandError(f"payload of {len(data)} bytes is too large (at most {MAX_PAYLOAD})")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CommandError(f"payload is not UTF-8 text (byte {e.start} is {data[e.start]:#04x})") from None
    params: Any = {}
    if text.strip():
        try:
            params = msgspec.json.decode(data)
        except RecursionError:
            raise CommandError("payload is nested too deeply") from None
        except msgspec.DecodeError as e:          # NaN, Infinity and 1e999 among them: strict JSON
            why = _AT.fullmatch(str(e)).group(1).removeprefix("JSON is malformed: ")
            raise CommandError(f"payload is not JSON ({why[:1].lower()}{why[1:]})") from None
    if not isinstance(params, dict):
        raise CommandError(f"payload must be a JSON object, got {type(params).__name__}")
    form = cmd.form_of(params)
    try:
        return msgspec.convert(params, form)
    except msgspec.ValidationError as e:
        raise CommandError(explain(str(e), form, params)) from None


_AT = re.compile(r"(.*?)(?: - at `\$(.*)`)?", re.S)
_STEP = re.compile(r"\.([^.\[]+)|\[(\d+)\]")


def explain(message: str, form: Any, params: dict[str, Any]) -> str:
    """msgspec's ValidationError `message` for `params` as the daemon says it: the key (path)
    at fault, what the published schema expects there, and the value given."""
    text, path = _AT.fullmatch(message).groups()
    steps = [k if k else int(i) for k, i in _STEP.findall(path or "")]
    root = form_schema(form)
    union = root.get("discriminator")
    if union is not None and _member(union, params) is None:
        steps = [union["propertyName"]]          # a union's tag missing or unknown: say the tags
    if not steps:
        node = _resolve(root, params)
        allowed = set(node.get("properties", {}))
        unknown = sorted(set(params) - allowed)
        missing = sorted(set(node.get("required", ())) - set(params))
        if unknown:
            return (f"unknown payload key(s) {', '.join(brief(k, 40) for k in unknown[:5])} "
                    f"(allowed: {', '.join(sorted(allowed)) or 'none'})")
        if missing:
            return f"missing payload key(s) {', '.join(map(repr, missing))}"
        return f"payload: {text}"
    value: Any = params
    node = root
    for step in steps:
        node = _resolve(node, params)
        if isinstance(step, str):
            node = node.get("properties", {}).get(step, {})
            value = value.get(step) if isinstance(value, dict) else None
        else:
            prefix = node.get("prefixItems", [])
            node = prefix[step] if step < len(prefix) else node.get("items", {})
            value = value[step] if isinstance(value, list) and step < len(value) else None
    node = _resolve(node, params)
    key = "".join(f"[{s}]" if isinstance(s, int) else s for s in steps)
    if (_is_number(value) and node.get("type") in ("number", "integer")
            and re.match(r"Expected `\w+` [<>]=? ", text)):
        return f"payload key {key!r}: {brief(value)} is out of range {number_range(node)}"
    return f"payload key {key!r}: expected {expected(node)}, got {brief(value)}"


def _follow(node: dict[str, Any]) -> dict[str, Any]:
    """`node`, or the definition its $ref points at."""
    return schema()["$defs"][node["$ref"].rsplit("/", 1)[-1]] if "$ref" in node else node


def _resolve(node: dict[str, Any], params: dict[str, Any]) -> dict[str, Any]:
    """`node` with its $ref followed; a tagged union: the member named by the payload's tag
    (unknown or missing: a node whose tag property lists every tag)."""
    node = _follow(node)
    union = node.get("discriminator")
    if union is None:
        return node
    member = _member(union, params)
    if member is None:
        return {"properties": {union["propertyName"]: {"enum": list(union["mapping"])}},
                "required": [union["propertyName"]]}
    return _follow({"$ref": member})


def _member(union: dict[str, Any], params: dict[str, Any]) -> str | None:
    """The $ref of the union member the payload's tag names; None if the tag is missing, not
    a string (a list is not even hashable) or no member's."""
    tag = params.get(union["propertyName"])
    return union["mapping"].get(tag) if isinstance(tag, str) else None


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _lit(v: Any) -> str:
    return v if isinstance(v, str) else json.dumps(v)


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(v)


def number_range(node: dict[str, Any]) -> str:
    """[lo, hi], (lo, hi], "at least lo", ... from a JSON Schema number's bounds; "" if none."""
    lo = node.get("minimum", node.get("exclusiveMinimum"))
    hi = node.get("maximum", node.get("exclusiveMaximum"))
    if lo is not None and hi is not None:
        return (f"{'(' if 'exclusiveMinimum' in node else '['}{_num(lo)}, {_num(hi)}"
                f"{')' if 'exclusiveMaximum' in node else ']'}")
    if lo is not None:
        return f"{'above' if 'exclusiveMinimum' in node else 'at least'} {_num(lo)}"
    if hi is not None:
        return f"{'below' if 'exclusiveMaximum' in node else 'at most'} {_num(hi)}"
    return ""


def expected(node: dict[str, Any]) -> str:
    """What a JSON Schema node accepts, in words (error messages and REMOTE.md's table)."""
    if "title" in node and node.get("type") != "object":
        return node["title"]
    if "enum" in node:
        values = node["enum"]
        return _lit(values[0]) if len(values) == 1 else "one of " + ", ".join(map(_lit, values))
    kind = node.get("type")
    if kind in ("number", "integer"):
        span = number_range(node)
        return ("a number" if kind == "number" else "an integer") + (f" in {span}" if span.startswith(("[", "(")) else
                                                                     f" {span}" if span else "")
    if kind == "string":
        return "a non-empty string" if node.get("minLength", 0) >= 1 else "a string"
    if kind == "array":
        n = node.get("minItems", 0), node.get("maxItems")
        count = f"{n[0]}-{n[1]} items" if n[1] is not None else f"at least {n[0]} items"
        return f"a list of {count}, each {expected(_resolve(node.get('items', {}), {}))}"
    if kind == "boolean":
        return "true or false"
    return "a JSON object" if kind == "object" else "a JSON value"


# ---------------------------------------------------------------------- the published files
def _forms() -> list[Any]:
    out: list[Any] = []
    for cmd in COMMANDS.values():
        out += [f for f in cmd.forms if f not in out]
    return out + [Accepted, Refused]


def allowed_in(states: frozenset[State]) -> str:
    if states == frozenset(State):
        return "any"
    if states == ANY_RUNNING:
        return "any but SHUTDOWN"
    return ", ".join(s.value for s in State if s in states)


@functools.cache
def _components() -> tuple[dict[Any, dict[str, Any]], dict[str, Any]]:
    """msgspec's JSON Schema of every form: {form: its schema (a $ref, or a union's anyOf)}, $defs."""
    forms = _forms()
    refs, defs = msgspec.json.schema_components(forms, ref_template="#/$defs/{name}")
    return dict(zip(forms, refs)), defs


def form_schema(form: Any) -> dict[str, Any]:
    return _components()[0][form]


@functools.cache
def schema() -> dict[str, Any]:
    """The JSON Schema document (2020-12) of every command's payload: `properties.<name>` is the
    payload of `cmd/<name>`, `$defs.Reply` every command's reply."""
    ref, defs = _components()
    commands = {}
    for name, cmd in COMMANDS.items():
        payload = ref[cmd.forms[0]] if len(cmd.forms) == 1 else {"oneOf": [ref[f] for f in cmd.forms]}
        commands[name] = {"description": f"{cmd.help}. Query standup/<robot_id>/cmd/{name} with this as its "
                                         f"JSON payload; allowed in {allowed_in(cmd.states)}. Reply, besides ok "
                                         f"and command: {cmd.reply.replace('`', '')}.", **payload}
    defs = {**defs, "Reply": {"description": "every reply to cmd/<name>, with the encoding application/json",
                     "oneOf": [ref[Accepted], ref[Refused]]}}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "standup daemon commands",
        "description": "The payload of each command query standup/<robot_id>/cmd/<name> (properties.<name>; "
                       "an empty payload is {}) and its reply ($defs/Reply). Written by "
                       "`python -m standup.daemon.remote.commands` from daemon/remote/commands.py: do not edit.",
        "type": "object",
        "properties": commands,
        "additionalProperties": False,
        "$defs": defs,
    }


@functools.cache
def schema_text() -> str:
    return json.dumps(schema(), indent=2, ensure_ascii=False) + "\n"


def _words(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", " ", name).lower()


def _keys(node: dict[str, Any], skip: str | None = None) -> str:
    """A Struct's keys for the table: required in bold, what each is and accepts, its default."""
    parts = []
    for key, s in node.get("properties", {}).items():
        if key == skip:
            continue
        mark = f"**`{key}`**" if key in node.get("required", ()) else f"`{key}`"
        about = f" ({s['description']})" if "description" in s else ""
        default = s.get("default")
        default = "" if default is None else f", default {_num(default) if _is_number(default) else json.dumps(default)}"
        parts.append(f"{mark}{about}: {expected(_resolve(s, {}))}{default}")
    return "; ".join(parts) or "none"


def _payload_cell(cmd: Command) -> str:
    if len(cmd.forms) > 1:
        return "<br>".join(f"{_words(f.__name__)}: {_keys(_follow(form_schema(f)))}" for f in cmd.forms)
    node = form_schema(cmd.forms[0])
    union = node.get("discriminator")
    if union is None:
        return _keys(_follow(node))
    tag = union["propertyName"]
    return "<br>".join(
        f"**`{tag}`** `{value}`" + ("" if (keys := _keys(_follow({"$ref": ref}), skip=tag)) == "none" else f" + {keys}")
        for value, ref in union["mapping"].items())


def table() -> str:
    rows = ["| name | payload keys (required **bold**) | allowed in | reply (besides `ok`, `command`) |",
            "|---|---|---|---|"]
    rows += [f"| `{name}` | {_payload_cell(cmd)} | {allowed_in(cmd.states)} | {cmd.reply} |"
             for name, cmd in COMMANDS.items()]
    return "\n".join(rows) + "\n"


def remote_md_text(current: str) -> str:
    """`current` (REMOTE.md) with the part between the table's markers written anew."""
    begin, end = current.index(TABLE_BEGIN) + len(TABLE_BEGIN), current.index(TABLE_END)
    return current[:begin] + "\n" + table() + current[end:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m standup.daemon.remote.commands",
                                 description="Write daemon/remote/commands.schema.json and daemon/remote/REMOTE.md's command "
                                             "table from the payload types in daemon/remote/commands.py.")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if either file is stale")
    args = ap.parse_args(argv)
    stale = []
    for path, text in ((SCHEMA_FILE, schema_text()), (REMOTE_MD, remote_md_text(REMOTE_MD.read_text()))):
        if not path.exists() or path.read_text() != text:
            stale.append(path)
            if not args.check:
                path.write_text(text)
    for path in stale:
        print(f"{path}: {'stale (python -m standup.daemon.remote.commands writes it)' if args.check else 'written'}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
