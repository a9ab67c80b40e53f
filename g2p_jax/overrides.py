"""``FIELD=VALUE`` assignments to (nested) dataclass configs, as the command line gives them:
``--set`` on a routine's :class:`g2p_jax.routines.TrainConfig`, ``--world`` on a task's world
config."""

from __future__ import annotations

import dataclasses
from typing import Any


def _parse_value(text: str, current: Any, field: str, flag: str) -> Any:
    """``text`` as a value of the type of ``current`` (bool, int, float, str or None; for a
    tuple of those, comma-separated elements typed like its elements, e.g. ``9,11``)."""
    if isinstance(current, tuple) and current and not any(
            isinstance(c, (tuple, list, dict)) for c in current):
        return tuple(_parse_value(part.strip(), current[min(i, len(current) - 1)], field, flag)
                     for i, part in enumerate(text.split(",")))
    try:
        if isinstance(current, bool):
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if current is None:
            return None if text.lower() == "none" else float(text)
        if isinstance(current, (int, float, str)):
            return type(current)(text)
    except ValueError:
        raise ValueError(f"{flag} {field}: {text!r} is not a {type(current).__name__}") from None
    raise ValueError(f"{flag} {field}: a {type(current).__name__} field cannot be set from the "
                     "command line")


def override(cfg: Any, assignment: str, prefix: str = "", flag: str = "--set") -> Any:
    """``cfg`` (a dataclass) with one ``a.b=value`` assignment applied to its nested dataclass
    fields, the value typed like the field's current one; unknown fields and badly typed
    values are ValueErrors naming them (and the option ``flag`` that gave them)."""
    field, sep, text = assignment.partition("=")
    if not sep or not field:
        raise ValueError(f"{flag} {prefix + assignment!r}: expected FIELD=VALUE")
    head, _, rest = field.partition(".")
    names = {f.name for f in dataclasses.fields(cfg)}
    if head not in names:
        raise ValueError(f"{flag} {prefix + field}: {type(cfg).__name__} has no field {head!r} "
                         f"(fields: {', '.join(sorted(names))})")
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"{flag} {prefix + field}: {head!r} has no fields")
        return dataclasses.replace(cfg, **{head: override(current, f"{rest}={text}",
                                                          f"{prefix}{head}.", flag)})
    return dataclasses.replace(cfg, **{head: _parse_value(text, current, prefix + field, flag)})


def override_all(cfg: Any, assignments: list[str] | tuple[str, ...], flag: str = "--set") -> Any:
    """``cfg`` with every assignment of ``assignments`` applied in order (:func:`override`)."""
    for assignment in assignments:
        cfg = override(cfg, assignment, flag=flag)
    return cfg
