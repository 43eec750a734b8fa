"""Remember how a component was built, so a checkpoint can rebuild it.

``RecordsInitArgs`` is a mixin for ``nn.Module`` components: it keeps the
arguments its constructor was called with. ``component_config`` turns a
component (and the components inside its arguments) into the plain
``{"class_path": ..., "init_args": {...}}`` dictionaries that LightningCLI and
jsonargparse read, so ``LFPModule`` can store the model as data (loadable
with ``torch.load(weights_only=True)``) rather than as pickled objects.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["RecordsInitArgs", "component_config"]

_PLAIN = (bool, int, float, str, type(None))


class RecordsInitArgs:
    """Mixin storing the bound constructor arguments of the most derived class in ``init_args``."""

    init_args: dict[str, Any]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        init = cls.__dict__.get("__init__")
        if init is None:
            return
        signature = inspect.signature(init)

        @functools.wraps(init)
        def recording_init(self: Any, *args: Any, **kw: Any) -> None:
            init(self, *args, **kw)
            if type(self) is cls:
                bound = signature.bind(self, *args, **kw)
                bound.apply_defaults()
                values = dict(bound.arguments)
                values.pop(next(iter(signature.parameters)))
                object.__setattr__(self, "init_args", values)

        cls.__init__ = recording_init  # type: ignore[method-assign]


def _class_path(obj: Any) -> str:
    cls = type(obj)
    return f"{cls.__module__}.{cls.__qualname__}"


def component_config(obj: Any, fallback: Callable[[Any], Any] | None = None) -> Any:
    """Plain-data description of ``obj`` (nested ``class_path``/``init_args`` dicts).

    Raises ``TypeError`` for an object that did not record its arguments
    (unless ``fallback`` handles it).
    """
    if isinstance(obj, _PLAIN):
        return obj
    if isinstance(obj, (tuple, list)):
        return [component_config(v, fallback) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): component_config(v, fallback) for k, v in obj.items()}
    recorded = getattr(obj, "init_args", None)
    if isinstance(obj, RecordsInitArgs) and isinstance(recorded, dict):
        return {
            "class_path": _class_path(obj),
            "init_args": {k: component_config(v, fallback) for k, v in recorded.items()},
        }
    if fallback is not None:
        return fallback(obj)
    raise TypeError(
        f"component_config: cannot describe a {_class_path(obj)} as configuration; "
        "derive it from lfp_lightning.model.RecordsInitArgs to make it rebuildable"
    )
