"""The documents a likelihood model carries in its ``fit_info`` (the site effect, the
peak-width term, the position offset): one reader of a document and one place to get or
set a block, so that each term's module only says how its fields map to its record."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from jaxpalp.io import check_schema


def read_document(doc, schema: str, version: int, where: str, build: Callable):
    """``build(doc)`` of a JSON document of ``schema`` v``version``.

    Raises:
        ValueError: naming ``where`` (and the field): not an object, another schema or
            version, a missing field, or a field ``build`` refuses.
    """
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(doc).__name__}")
    check_schema(doc, schema, version, where)
    try:
        return build(doc)
    except KeyError as e:
        raise ValueError(f"{where}: missing field {e.args[0]!r}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None


def block_of(model, key: str, parse: Callable, where: str = "model"):
    """``parse(doc, where)`` of the model's ``fit_info[key]``, or None where it has none
    (a malformed block is named ``where.fit_info.key``)."""
    doc = (model.meta.get("fit_info") or {}).get(key)
    return None if doc is None else parse(doc, f"{where}.fit_info.{key}")


def with_block(model, key: str, doc: dict | None, how: str = ""):
    """The model with ``doc`` as its ``fit_info[key]`` (None: removed), ``how`` recorded in
    the document's ``meta.provenance``."""
    meta = dict(model.meta)
    fi = dict(meta.get("fit_info") or {})
    if doc is None:
        fi.pop(key, None)
    else:
        if how:
            doc = dict(doc, meta=dict(doc.get("meta", {}), provenance=how))
        fi[key] = doc
    meta["fit_info"] = fi
    return dataclasses.replace(model, meta=meta)


def check_axes(record: str, depths_mm, stiffnesses):
    """A term's condition depths and stiffness levels as float arrays, each finite and
    increasing (ValueError naming ``record.field`` otherwise)."""
    import numpy as np

    d = np.asarray(depths_mm, float)
    k = np.asarray(stiffnesses, float)
    for name, a in (("depths_mm", d), ("stiffnesses", k)):
        if a.ndim != 1 or a.size < 1 or not np.all(np.isfinite(a)) or np.any(np.diff(a) <= 0):
            raise ValueError(f"{record}.{name}: expected finite increasing values, got "
                             f"{a.tolist()}")
    return d, k
