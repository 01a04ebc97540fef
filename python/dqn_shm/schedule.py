"""Epsilon schedules with the Rust actor's spec grammar (common/rollout/src/schedule.rs):
`NAME[:P1[:P2]][,min=F][,end=F]`, e.g. `exp:0.9999`, `linear:25000`, `log:10`,
`inverse:0.003`, `sin:0.9999:0.5`, `const:0.1`, `linear:8000,end=0.04`."""

import math

DEFAULTS = {
    "exp": [0.9999],
    "linear": [25000.0],
    "log": [10.0],
    "inverse": [0.003],
    "sin": [0.9999, 0.5],
    "const": [None],
}


class ScheduleError(ValueError):
    """A schedule spec that does not parse or is out of range."""


def _number(name, text):
    try:
        v = float(text)
    except ValueError:
        raise ScheduleError(f"parameter {name} = '{text}' is not a number") from None
    if math.isnan(v):
        raise ScheduleError(f"parameter {name} = {text} is out of range: must be a number")
    return v


class Schedule:
    """Epsilon as a pure function of the actor's env steps."""

    def __init__(self, spec):
        spec = spec.strip()
        if not spec:
            raise ScheduleError("empty schedule spec; expected e.g. exp:0.9999, linear:25000")
        head, *options = spec.split(",")
        name, *params = [p.strip() for p in head.split(":")]
        if name not in DEFAULTS:
            raise ScheduleError(
                f"unknown schedule '{name}'; expected one of exp, linear, log, inverse, sin, const"
            )
        defaults = DEFAULTS[name]
        if len(params) > len(defaults):
            raise ScheduleError(
                f"schedule '{name}' takes at most {len(defaults)} parameter(s), got {len(params)}"
            )
        values = []
        for i, default in enumerate(defaults):
            if i < len(params):
                values.append(_number(f"P{i + 1}", params[i]))
            elif default is None:
                raise ScheduleError(f"schedule '{name}' needs parameter E")
            else:
                values.append(default)
        self.min = 0.0
        self.end = 0.0
        for option in options:
            key, sep, value = option.partition("=")
            key = key.strip()
            if not sep or key not in ("min", "end") or (key == "end" and name != "linear"):
                raise ScheduleError(
                    f"unknown option '{option}'; allowed: min=F (any schedule), end=F (linear only)"
                )
            v = _number(key, value)
            if key == "min":
                if not 0.0 <= v <= 1.0:
                    raise ScheduleError(f"parameter min = {v} is out of range: must be in [0, 1]")
                self.min = v
            else:
                if not 0.0 <= v < 1.0:
                    raise ScheduleError(f"parameter end = {v} is out of range: must be in [0, 1)")
                self.end = v
        if name in ("exp", "sin") and not 0.0 < values[0] <= 1.0:
            raise ScheduleError(f"parameter B = {values[0]} is out of range: must be in (0, 1]")
        if name in ("linear", "log") and not (values[0] > 0.0 and math.isfinite(values[0])):
            raise ScheduleError(f"parameter {values[0]} is out of range: must be finite and > 0")
        if name == "inverse" and not (values[0] >= 0.0 and math.isfinite(values[0])):
            raise ScheduleError(f"parameter C = {values[0]} is out of range: must be finite and >= 0")
        if name == "sin" and not math.isfinite(values[1]):
            raise ScheduleError(f"parameter W = {values[1]} is out of range: must be finite")
        if name == "const" and not 0.0 <= values[0] <= 1.0:
            raise ScheduleError(f"parameter E = {values[0]} is out of range: must be in [0, 1]")
        self.name = name
        self.params = values
        self.spec = spec

    def epsilon(self, t):
        """Epsilon at env step `t`."""
        p = self.params
        if self.name == "exp":
            raw = p[0] ** t
        elif self.name == "linear":
            raw = max(self.end, 1.0 - (1.0 - self.end) * t / p[0])
        elif self.name == "log":
            raw = max(0.0, 1.0 - math.log(t + 1.0) / p[0])
        elif self.name == "inverse":
            raw = 1.0 / (1.0 + p[0] * t)
        elif self.name == "sin":
            raw = p[0] ** t * abs(math.sin(p[1] * t))
        else:
            raw = p[0]
        return max(raw, self.min)

    def __repr__(self):
        return f"Schedule({self.spec!r})"
