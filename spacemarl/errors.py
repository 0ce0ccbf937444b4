"""User-facing errors: one clear message, no traceback wall."""


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the key, the value and the valid choices."""


def check_choice(key: str, value: object, choices: tuple | list) -> None:
    """Raise ConfigError unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ConfigError(f"{key}={value!r} is not valid; choose one of: {', '.join(map(str, choices))}")


def check_range(key: str, value: float, low: float | None = None, high: float | None = None,
                low_inclusive: bool = True, high_inclusive: bool = True) -> None:
    """Raise ConfigError unless ``low <= value <= high`` (bounds optional, inclusivity configurable)."""
    ok = True
    if low is not None:
        ok &= value >= low if low_inclusive else value > low
    if high is not None:
        ok &= value <= high if high_inclusive else value < high
    if not ok:
        lo = "" if low is None else ("[" if low_inclusive else "(") + f"{low}"
        hi = "" if high is None else f"{high}" + ("]" if high_inclusive else ")")
        if low is not None and high is not None:
            valid = f"{lo}, {hi}"
        elif low is not None:
            valid = (">= " if low_inclusive else "> ") + f"{low}"
        else:
            valid = ("<= " if high_inclusive else "< ") + f"{high}"
        raise ConfigError(f"{key}={value!r} is out of range; valid: {valid}")
