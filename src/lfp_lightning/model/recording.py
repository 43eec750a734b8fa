"""Remember how a component was built, so a checkpoint can rebuild it.

``RecordsInitArgs`` is a mixin for components (``nn.Module`` or not): its
``__new__`` binds the constructor arguments to the class's ``__init__``
signature (defaults applied) and keeps them in ``init_args``. Constructors
stay ordinary ``__init__`` methods, untouched; a subclass without its own
``__init__`` records the arguments of the one it inherits.

``component_config`` turns a component (and the components inside its
arguments) into the plain ``{"class_path": ..., "init_args": {...}}``
dictionaries that LightningCLI and jsonargparse read, so ``LFPModule`` can
store the model as data (loadable with ``torch.load(weights_only=True)``)
rather than as pickled objects. An object that recorded nothing (e.g. a plain
``nn.Module`` of a user) raises ``ConfigNotRecordedError`` naming where it
sits; ``LFPModule`` then stores weights only (see its docstring).
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

__all__ = ["ConfigNotRecordedError", "RecordsInitArgs", "component_config", "recorded_init_args"]

_PLAIN = (bool, int, float, str, type(None))


class ConfigNotRecordedError(TypeError):
    """An object inside a configuration did not record its constructor arguments."""


def recorded_init_args(cls: type, args: tuple[Any, ...], kwargs: dict[str, Any]) -> dict[str, Any] | None:
    """``{name: value}`` of ``cls(*args, **kwargs)`` by ``cls.__init__``'s signature, defaults applied.

    Keyword arguments caught by ``**kwargs`` are kept by name; None when the call does not fit the
    signature (``__init__`` then raises) or passes extra positional arguments (``*args``, no names).
    """
    try:
        signature = inspect.signature(cls.__init__)  # type: ignore[misc]  # the class's own, not an instance's
        bound = signature.bind(None, *args, **kwargs)
    except (TypeError, ValueError):
        return None
    bound.apply_defaults()
    values: dict[str, Any] = {}
    for index, (name, value) in enumerate(bound.arguments.items()):
        kind = signature.parameters[name].kind
        if index == 0:
            continue  # self
        if kind is inspect.Parameter.VAR_POSITIONAL:
            if value:
                return None
        elif kind is inspect.Parameter.VAR_KEYWORD:
            values.update(value)
        else:
            values[name] = value
    return values


class RecordsInitArgs:
    """Mixin keeping the constructor arguments of the object's own class in ``init_args`` (set in ``__new__``)."""

    init_args: dict[str, Any]

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        obj = super().__new__(cls)
        # copy/pickle call __new__ without arguments; the copied state then brings init_args back
        values = recorded_init_args(cls, args, kwargs)
        if values is not None:
            object.__setattr__(obj, "init_args", values)  # before nn.Module.__init__, so not its __setattr__
        return obj


def _class_path(obj: Any) -> str:
    cls = type(obj)
    return f"{cls.__module__}.{cls.__qualname__}"


def component_config(obj: Any, where: str = "") -> Any:
    """Plain-data description of ``obj`` (nested ``class_path``/``init_args`` dicts).

    ``where`` names ``obj`` in error messages (e.g. ``"net"``); nested objects get ``where.init_args.name``.
    Raises ``ConfigNotRecordedError`` for an object that recorded no arguments.
    """
    if isinstance(obj, _PLAIN):
        return obj
    if isinstance(obj, (tuple, list)):
        return [component_config(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, Mapping):
        return {str(k): component_config(v, f"{where}.{k}" if where else str(k)) for k, v in obj.items()}
    recorded = getattr(obj, "init_args", None)
    if isinstance(obj, RecordsInitArgs) and isinstance(recorded, dict):
        inner = f"{where}.init_args" if where else "init_args"
        return {
            "class_path": _class_path(obj),
            "init_args": {k: component_config(v, f"{inner}.{k}") for k, v in recorded.items()},
        }
    raise ConfigNotRecordedError(
        f"component_config: {where or 'the object'} is a {_class_path(obj)}, which did not record its "
        "constructor arguments; derive its class from lfp_lightning.model.RecordsInitArgs (a mixin, the "
        "constructor stays as it is) to make it rebuildable from a checkpoint"
    )
