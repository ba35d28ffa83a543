"""Error types shared by every CBC package.

Every bad input must end in one clear message that names the file, field or
parameter and what was expected.  Code raises these; command-line entry points
catch `CbcError` and print it without a traceback.
"""

from __future__ import annotations


class CbcError(Exception):
    """Base class: the message is meant for the user, as is."""


class ConfigError(CbcError):
    """An impossible parameter value, raised before any work starts."""

    def __init__(self, parameter: str, value: object, expected: str) -> None:
        super().__init__(f"parameter {parameter}={value!r} is invalid: expected {expected}")
        self.parameter = parameter
        self.value = value
        self.expected = expected


class InputError(CbcError):
    """A file (dataset, bag, checkpoint, model) that cannot be used."""

    def __init__(self, path: object, field: str | None, problem: str) -> None:
        where = f"{path}" + (f", field '{field}'" if field else "")
        super().__init__(f"{where}: {problem}")
        self.path = path
        self.field = field
        self.problem = problem


def require_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                  lo_open: bool = False, hi_open: bool = False) -> None:
    """Raise ConfigError unless lo <= value <= hi (open ends where asked)."""
    ok = value == value  # NaN fails every comparison
    if lo is not None:
        ok = ok and (value > lo if lo_open else value >= lo)
    if hi is not None:
        ok = ok and (value < hi if hi_open else value <= hi)
    if not ok:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise ConfigError(name, value, f"a value in {left}{lo_s}, {hi_s}{right}")


def require_choice(name: str, value: str, choices: tuple[str, ...] | list[str]) -> None:
    if value not in choices:
        raise ConfigError(name, value, "one of " + ", ".join(choices))


def read_yaml(path, what: str):
    """The YAML document of a file; InputError naming the file when it cannot be read or parsed.
    what: what the file is, for the message ("camera file", "parameters file")."""
    import yaml
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InputError(path, None, f"cannot read {what} ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise InputError(path, None, f"not valid YAML ({exc})") from None


def read_parameters_file(path) -> dict:
    """{node name: its ros__parameters} of a ROS 2 parameters file; InputError naming the file
    (and the node) when it is not one."""
    doc = read_yaml(path, "parameters file")
    if not isinstance(doc, dict) or not doc:
        raise InputError(path, None, "expected a ROS 2 parameters file: {node name: {ros__parameters: {...}}}")
    for node, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get("ros__parameters"), dict):
            raise InputError(path, f"{node}.ros__parameters", "missing or not a mapping of parameters")
    return {node: body["ros__parameters"] for node, body in doc.items()}
