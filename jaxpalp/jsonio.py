"""The one bounded JSON reader: every JSON the project reads from a file or a peer.

A file a lab hands the toolkit (a phantom map, a calibration or few-shot plan, a
site-effect file, a population prior, a run log's header, records and pending entry) and
a message a rig sends are read through :func:`loads` / :func:`read_json`, under bounds:

* size: at most ``max_bytes`` (checked before the file is read whole);
* nesting: at most ``max_depth`` levels of arrays / objects (the standard library's
  parser recurses, so 100,000 nested brackets would otherwise end in a
  ``RecursionError``; here they are a named error);
* numbers: no ``NaN`` / ``Infinity`` literal, no float literal that overflows to
  infinity, integers of at most ``max_int_digits`` digits where a bound is asked for;
* text: UTF-8.

Whatever breaks a bound raises :class:`JSONBoundsError` (a ``ValueError``) whose text
names the file or message and the bound, so a command-line tool exits 2 with it.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

__all__ = ["MAX_FILE_BYTES", "MAX_FILE_DEPTH", "JSONBoundsError", "JSONSyntaxError", "loads",
           "read_json"]

#: Largest JSON file read (bytes): a 3,750-sweep plan or a long run log's header is well
#: under a megabyte.
MAX_FILE_BYTES = 64 << 20
#: Deepest nesting of arrays / objects accepted in a file (a phantom map nests 4 deep).
MAX_FILE_DEPTH = 32


class JSONBoundsError(ValueError):
    """A JSON document that is not JSON, or that breaks one of the reader's bounds."""


class JSONSyntaxError(JSONBoundsError):
    """A document that is not UTF-8 JSON at all (as opposed to JSON past a bound)."""


def _refuse_constant(name: str):
    raise JSONBoundsError(f"expected finite numbers, got {name}")


def _check_tree(doc, max_depth: int, max_int_digits: int | None) -> None:
    """Nesting, finite floats and integer length, walked iteratively (no recursion)."""
    int_cap = None if max_int_digits is None else 10 ** max_int_digits
    stack = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            if depth > max_depth:
                raise JSONBoundsError(f"expected JSON nested at most {max_depth} deep")
            stack.extend((v, depth + 1) for v in (node.values() if isinstance(node, dict)
                                                  else node))
        elif isinstance(node, float):
            if not math.isfinite(node):
                raise JSONBoundsError("expected finite numbers, got a literal beyond the "
                                      "float range")
        elif int_cap is not None and type(node) is int and abs(node) >= int_cap:
            raise JSONBoundsError(f"expected integers of at most {max_int_digits} digits, "
                                  f"got one of {len(str(abs(node)))}")


def loads(text: str | bytes | bytearray | memoryview, where: str = "document", *,
          max_bytes: int | None = None, max_depth: int = MAX_FILE_DEPTH,
          max_int_digits: int | None = None) -> Any:
    """Parse one JSON document under the bounds of the module docstring.

    Args:
        text: the document (UTF-8 bytes or text).
        where: what to name in an error (a file name, "header").
        max_bytes: largest accepted size (bytes of the UTF-8 text; default
            :data:`MAX_FILE_BYTES`).
        max_depth: deepest accepted nesting of arrays / objects.
        max_int_digits: longest accepted integer literal (digits); None: Python's own
            limit.

    Returns:
        The parsed document.

    Raises:
        JSONBoundsError: ``"{where}: expected ..."``, naming the bound;
            :class:`JSONSyntaxError` where the text is not UTF-8 JSON.
    """
    max_bytes = MAX_FILE_BYTES if max_bytes is None else max_bytes
    n = len(text.encode() if isinstance(text, str) else text)
    if n > max_bytes:
        raise JSONBoundsError(f"{where}: expected at most {max_bytes} bytes, got {n}")
    try:
        raw = text if isinstance(text, str) else bytes(text).decode("utf-8")
        doc = json.loads(raw, parse_constant=_refuse_constant)
        _check_tree(doc, max_depth, max_int_digits)
    except JSONBoundsError as e:
        raise JSONBoundsError(f"{where}: {e}") from None
    except RecursionError:
        raise JSONBoundsError(f"{where}: expected JSON nested at most {max_depth} deep") \
            from None
    except UnicodeDecodeError:
        raise JSONSyntaxError(f"{where}: expected UTF-8 JSON") from None
    except ValueError as e:  # JSONDecodeError, and an integer past Python's digit limit
        raise JSONSyntaxError(f"{where}: expected JSON ({e})") from None
    return doc


def read_json(path: str | os.PathLike, where: str | None = None, *,
              max_bytes: int | None = None, max_depth: int = MAX_FILE_DEPTH) -> Any:
    """Read one JSON file under the bounds (its size checked before it is read).

    Args:
        path: the file.
        where: what to name in an error (default: the path).
        max_bytes: largest accepted file (bytes; default :data:`MAX_FILE_BYTES`).
        max_depth: as in :func:`loads`.

    Raises:
        JSONBoundsError: naming the file and the bound or the syntax error.
        FileNotFoundError: no such file.
    """
    p = Path(path)
    where = str(p) if where is None else where
    max_bytes = MAX_FILE_BYTES if max_bytes is None else max_bytes
    size = p.stat().st_size
    if size > max_bytes:
        raise JSONBoundsError(f"{where}: expected at most {max_bytes} bytes, got {size}")
    return loads(p.read_bytes(), where, max_bytes=max_bytes, max_depth=max_depth)
