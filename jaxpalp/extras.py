"""Optional dependencies (pyproject extras) and the error that names the one to install.

matplotlib (the ``plot`` extra: figures of the demo and the evaluation report), pyzmq
(the ``rig`` extra: the networked rig, ``jaxpalp palpate --rig zmq:...`` and
``jaxpalp rig-server``), mcap (the ``mcap`` extra: ``jaxpalp export --mcap``),
mcap-ros2-support (the ``ros2`` extra: ``jaxpalp export --mcap --encoding ros2``) and
foxglove-sdk (the ``foxglove`` extra: ``--foxglove``, the live Foxglove server) are
imported only where they are used, through :func:`import_extra`, so that
``import jaxpalp, models, fitting, hw`` needs none of them.
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: extra name -> the distributions it installs (pyproject.toml's optional-dependencies).
EXTRAS = {"plot": ("matplotlib",), "rig": ("pyzmq",), "mcap": ("mcap",),
          "ros2": ("mcap", "mcap-ros2-support"), "foxglove": ("foxglove-sdk",)}


class MissingExtraError(ModuleNotFoundError):
    """An optional dependency is not installed; the message says which extra installs it."""


def import_extra(module: str, extra: str) -> ModuleType:
    """Import ``module`` (e.g. "matplotlib.pyplot", "zmq"), provided by ``extra``.

    Raises:
        MissingExtraError: the module (or its top-level package) is not installed; the
            message names the extra: ``pip install 'jaxpalp[rig]'``.
        ValueError: ``extra`` is not one of :data:`EXTRAS`.
    """
    if extra not in EXTRAS:
        raise ValueError(f"extra: expected one of {tuple(EXTRAS)}, got {extra!r}")
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = module.split(".")[0]
        if e.name is None or e.name.split(".")[0] != top:
            raise  # something else is missing inside an installed package
        raise MissingExtraError(
            f"{module} is not installed: it comes with the {extra!r} extra "
            f"(pip install 'jaxpalp[{extra}]')", name=e.name) from e
