"""``load_adapter``: build the adapter a campaign config names (docs/design.md "Contracts")."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

from adapters.contract import Adapter

# kind -> "module:function" taking the whole (validated) campaign config as a plain dict.
BUILTIN_ADAPTERS: dict[str, str] = {
    "simulated": "adapters.simulated:from_config",
    "keba": "adapters.keba:from_config",
    # The physics-engine cell; needs the mujoco extra (a one-line error names it otherwise).
    "mujoco": "adapters.mujoco_cell:from_config",
}


def _import_target(target: str) -> Callable[..., Any]:
    module_name, sep, attr = target.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"adapter target {target!r} must look like 'package.module:Factory'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"adapter target {target!r} cannot be imported: {exc}") from exc
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"adapter target {target!r}: module has no callable {attr!r}")
    return factory


def load_adapter(config: Mapping[str, Any]) -> Adapter:
    """Build the adapter of a campaign config.

    Parameters
    ----------
    config : mapping
        The whole campaign config as plain data (its ``[adapter]`` table holds ``kind``, and
        for ``kind = "python"`` a ``target = "package.module:Factory"``, plus ``options``),
        or just the ``[adapter]`` table itself.

    Returns
    -------
    Adapter
        ``simulated``, ``mujoco`` and ``keba`` get the whole config (they read ``[cell]`` too);
        ``python`` returns ``Factory(**options)``.

    Raises
    ------
    ValueError
        One line naming the kind or target that is wrong.
    """
    section = config.get("adapter", config)
    kind = section.get("kind")
    options = dict(section.get("options") or {})
    if kind == "python":
        target = section.get("target")
        if not isinstance(target, str):
            raise ValueError("adapter kind 'python' needs target = 'package.module:Factory'")
        try:
            adapter = _import_target(target)(**options)
        except TypeError as exc:
            raise ValueError(f"adapter target {target!r} rejected its options: {exc}") from exc
        name = target
    elif kind in BUILTIN_ADAPTERS:
        full = dict(config) if "adapter" in config else {"adapter": dict(section)}
        adapter = _import_target(BUILTIN_ADAPTERS[kind])(full)
        name = kind
    else:
        kinds = ", ".join([*BUILTIN_ADAPTERS, "python"])
        raise ValueError(f"unknown adapter kind {kind!r} (expected one of: {kinds})")
    if not callable(getattr(adapter, "run_trial", None)) or not callable(
        getattr(adapter, "close", None)
    ):
        raise ValueError(f"adapter {name!r} returned {type(adapter).__name__}, which has no "
                         "run_trial/close methods")
    return adapter
