"""The parameter file of ``rossgc serve --params FILE``: read at start, written after every accepted set.

Format: QGroundControl's parameter file (QGC's "Save to file" / "Load from file" read and write it), one
parameter a line, tab-separated, '#' starts a comment:

    # Vehicle-Id Component-Id Name Value Type
    1	1	RTL_RETURN_ALT	10	9

Type is the MAV_PARAM_TYPE (9 REAL32, 6 INT32); values in the parameter's unit. Lines of two fields,
``NAME VALUE`` (MAVProxy's ``param save``), are read too. Written: the acting parameters whose value
differs from the default (as PX4 keeps only changed parameters), through a temporary file and a rename:
a crash mid-write leaves the old file. Read: every line must name a known parameter once, with a
number in its range and, when given, this vehicle's ids and the parameter's type; a read-only
parameter may appear only with the value it has (so that a full QGC export loads). A missing file is
an empty one (it is written at the first set), if its folder exists. Any other problem is a
:class:`ParamFileError` naming the file, the line and the field.
"""
from __future__ import annotations

import math
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from rossgc_mav.gcs.param_table import INT32, REAL32, ParamTable

__all__ = ["ParamFileError", "read", "write", "attach", "TYPE_CODE"]

TYPE_CODE = {REAL32: 9, INT32: 6}  # MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_INT32
_SEP = re.compile(r"[\t ,]+")


class ParamFileError(ValueError):
    """A parameter file that cannot be used; the message names the file, the line and the field."""


def _text(kind: str, value: float) -> str:
    """The shortest text that reads back as the same float32 (REAL32) or the integer (INT32)."""
    return str(int(value)) if kind == INT32 else str(np.float32(value))


def read(path: str | os.PathLike, table: ParamTable) -> dict[str, float]:
    """The acting parameter values in ``path`` ({} when it does not exist), checked against ``table``
    (not changed); ParamFileError on the first problem."""
    path = Path(path)
    if not path.exists():
        if not path.parent.is_dir():
            raise ParamFileError(f"{path}: its folder {path.parent} does not exist")
        return {}
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ParamFileError(f"{path}: cannot be read: {e}") from None
    values, seen = {}, {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        where = f"{path}:{number}"
        fields = _SEP.split(line)
        if len(fields) == 5:
            ids, name, value_text, type_text = fields[0:2], fields[2], fields[3], fields[4]
        elif len(fields) == 2:
            ids, (name, value_text), type_text = None, fields, None
        else:
            raise ParamFileError(f"{where}: expected 'SYS COMP NAME VALUE TYPE' (QGroundControl) or 'NAME VALUE', "
                                 f"found {len(fields)} fields: {raw.strip()!r}")
        if name not in table:
            raise ParamFileError(f"{where}: unknown parameter {name!r}")
        if name in seen:
            raise ParamFileError(f"{where}: {name} given twice (first at line {seen[name]})")
        seen[name] = number
        d = table.definition(name)
        if ids is not None:
            for field, text_id, own in (("Vehicle-Id", ids[0], "MAV_SYS_ID"), ("Component-Id", ids[1], "MAV_COMP_ID")):
                if not (text_id.isdigit() and int(text_id) == table.value(own)):
                    raise ParamFileError(f"{where}: {field} {text_id!r} is not this vehicle's {own} "
                                         f"{int(table.value(own))}")
            if type_text != str(TYPE_CODE[d.type]):
                raise ParamFileError(f"{where}: {name} is {d.type} (Type {TYPE_CODE[d.type]}), found Type {type_text!r}")
        try:
            value = float(value_text)
        except ValueError:
            raise ParamFileError(f"{where}: {name}: Value {value_text!r} is not a number") from None
        if d.read_only:
            if not (math.isfinite(value) and math.isclose(value, table.value(name), rel_tol=1e-6, abs_tol=1e-9)):
                raise ParamFileError(f"{where}: {name} is read-only ({d.read_only}): it is "
                                     f"{_text(d.type, table.value(name))} here, the file says {value_text}")
            continue
        why = table.refusal(name, value)
        if why:
            raise ParamFileError(f"{where}: {why}")
        values[name] = value
    return values


def write(path: str | os.PathLike, table: ParamTable) -> None:
    """Write the table's changed acting parameters to ``path`` (a temporary file, then a rename)."""
    path = Path(path)
    sys_id, comp_id = int(table.value("MAV_SYS_ID")), int(table.value("MAV_COMP_ID"))
    lines = ["# rossgc-mav parameters (QGroundControl format): only those that differ from the defaults",
             "# Vehicle-Id\tComponent-Id\tName\tValue\tType"]
    for name, value in table.changed().items():
        kind = table.definition(name).type
        lines.append(f"{sys_id}\t{comp_id}\t{name}\t{_text(kind, value)}\t{TYPE_CODE[kind]}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def attach(path: str | os.PathLike, table: ParamTable) -> dict[str, float]:
    """Load ``path`` into ``table`` and have every accepted set write it; the values loaded.
    ParamFileError (nothing changed) when the file cannot be used."""
    values = read(path, table)
    try:
        table.load(values)
    except ValueError as e:  # read() checked each value: not expected
        raise ParamFileError(f"{path}: {e}") from None
    table.on_set = lambda t: write(path, t)
    return values
