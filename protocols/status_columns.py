"""The compact fleet status (schema ``fleet-status/2``): the rovers column-wise.

``fleet-status/1`` carries ``"rovers": [{...}, {...}, ...]``, one object per rover; for a big
fleet its encoding is most of the status cost (1000 rovers: ~550 kB, ~20 ms of json.dumps).
``fleet-status/2`` is the same payload with ``rovers`` as columns::

    "rovers": {"n": 1000,
               "columns": {"sysid": [1, 2, ...], "phase": ["ACTIVE", ...], "pose.x": [..], ...},
               "const":   {"reason": null, "drops.bad_crc": 0, ...},
               "sparse":  {"rejected": {"17": {"jump": 3}}}}

- a field every rover has is a column (a list of R values), or, when every rover has the same
  value, a ``const`` (one value);
- a nested object (``pose``, ``drops``) is flattened one level to ``field.sub`` columns, with a
  ``field`` column (or const) saying whether the rover has it (``true``) or ``null``;
- a field only some rovers have is ``sparse``: rover index (a string, JSON keys are) -> value.

:func:`columns_to_rovers` gives back exactly the list of ``fleet-status/1`` (the row order, the
values; key order aside): ``protocols.keys.check_status_schema`` does so for every reader, so a
reader of fleet-status/1 reads both. Pure, no imports of the project.
"""

from __future__ import annotations

from operator import itemgetter
from typing import Any

COMPACT_SCHEMA = "fleet-status/2"


def _same(vals: list) -> bool:
    """Every value equal to the first, of its type (so 1 and True differ)."""
    return vals.count(vals[0]) == len(vals) and len(set(map(type, vals))) == 1


def _flatten(name: str, values: list) -> dict[str, list]:
    """``name``'s values as columns: itself, or (every value an object or null, of scalars) its
    presence and one column per sub-field."""
    present = [v for v in values if v is not None]
    if not present or not all(type(v) is dict for v in present):
        return {name: values}
    keys0 = present[0].keys()
    if any(v.keys() != keys0 for v in present) or any(type(x) is dict for x in present[0].values()):
        return {name: values}
    cols = {name: [None if v is None else True for v in values]}
    if len(present) == len(values):
        for s in keys0:
            cols[f"{name}.{s}"] = list(map(itemgetter(s), values))
    else:
        for s in keys0:
            cols[f"{name}.{s}"] = [None if v is None else v[s] for v in values]
    return cols


def pack(n: int, columns: dict[str, list], sparse: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The ``rovers`` of fleet-status/2 from full columns (R values each, nested fields already
    flattened): a column whose values are all the same becomes a const."""
    cols: dict[str, list] = {}
    const: dict[str, Any] = {}
    for c, vals in columns.items():
        if n and _same(vals):
            const[c] = vals[0]
        else:
            cols[c] = vals
    return {"n": n, "columns": cols, "const": const, "sparse": sparse or {}}


def rovers_to_columns(rovers: list[dict]) -> dict[str, Any]:
    """The ``rovers`` of fleet-status/2 from the list of fleet-status/1."""
    n = len(rovers)
    names: dict[str, None] = {}
    if n:
        keys0 = rovers[0].keys()
        names = dict.fromkeys(keys0)
        if any(r.keys() != keys0 for r in rovers):  # some fields on some rovers only
            for r in rovers:
                names.update(dict.fromkeys(r))
    columns: dict[str, list] = {}
    const: dict[str, Any] = {}
    sparse: dict[str, dict[str, Any]] = {}
    for k in names:
        try:
            values = list(map(itemgetter(k), rovers))
        except KeyError:
            sparse[k] = {str(i): r[k] for i, r in enumerate(rovers) if k in r}
            continue
        for c, vals in _flatten(k, values).items():
            if _same(vals):
                const[c] = vals[0]
            else:
                columns[c] = vals
    return {"n": n, "columns": columns, "const": const, "sparse": sparse}


def columns_to_rovers(cols: dict[str, Any]) -> list[dict]:
    """The list of fleet-status/1 rovers from the ``rovers`` of fleet-status/2; ValueError if malformed."""
    try:
        n = int(cols["n"])
        columns, const, sparse = cols.get("columns", {}), cols.get("const", {}), cols.get("sparse", {})
        if any(len(v) != n for v in columns.values()):
            raise ValueError("a column's length is not n")
        flat = {**{k: [v] * n for k, v in const.items()}, **columns}
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"malformed compact rovers: {exc!r}") from None
    nested = {k.split(".", 1)[0] for k in flat if "." in k}
    rovers: list[dict] = [{} for _ in range(n)]
    for k, vals in flat.items():
        if "." in k:
            continue
        if k in nested:
            subs = [(s.split(".", 1)[1], flat[s]) for s in flat if s.startswith(k + ".")]
            for i, r in enumerate(rovers):
                r[k] = None if vals[i] is None else {s: v[i] for s, v in subs}
        else:
            for r, v in zip(rovers, vals):
                r[k] = v
    for k, by_index in sparse.items():
        for i, v in by_index.items():
            rovers[int(i)][k] = v
    return rovers
