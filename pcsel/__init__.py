"""pcsel: pick the few representative surfaces out of a large set.

>>> import pcsel
>>> sel = pcsel.select("distorted-sphere", epsilon=1.5, levels=32)  # doctest: +SKIP
>>> sel.representatives, sel.paths, sel.edges                          # doctest: +SKIP
>>> sel.save("res/")                                                   # doctest: +SKIP

``import pcsel`` is cheap: the public names below are imported on first use
(PEP 562), so ``pcsel --help`` does not load NumPy's heavy friends (POT,
scikit-learn, Open3D, VTK, scikit-image, SciPy).
"""

__version__ = "0.1.0"

import sys as _sys
from importlib import import_module as _import_module
from types import ModuleType as _ModuleType

from .errors import InputError, ParameterError, PcselError, SolverError  # noqa: E402  (stdlib only)

# public name -> (submodule, attribute); attribute None: the submodule itself
_LAZY = {
    "select": ("pipeline", "select"),
    "Selection": ("selection", "Selection"),
    "Volume": ("isosurface", "Volume"),
    "read_volume": ("io", "read_volume"),
    "datasets": ("datasets", None),
    "mcf_distance": ("transport", "mcf_distance"),
    "transport_plan": ("transport", "transport_plan"),
    "TransportPlan": ("transport", "TransportPlan"),
    "hausdorff": ("hausdorff", "hausdorff"),
    "surfaces": ("surfaces", None),
    "Parametric": ("surfaces", "Parametric"),
    "Implicit": ("surfaces", "Implicit"),
    "BezierPatch": ("surfaces", "BezierPatch"),
    "BezierTriangle": ("surfaces", "BezierTriangle"),
}

__all__ = [
    "select", "Selection", "Volume", "read_volume", "datasets",
    "mcf_distance", "transport_plan", "TransportPlan", "hausdorff",
    "surfaces", "Parametric", "Implicit", "BezierPatch", "BezierTriangle",
    "PcselError", "InputError", "ParameterError", "SolverError", "__version__",
]


def __getattr__(name: str):
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    sub = _import_module(f"{__name__}.{module}")
    value = sub if attr is None else getattr(sub, attr)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


class _Package(_ModuleType):
    """Keeps ``pcsel.hausdorff`` the function, as the eager ``from .hausdorff import hausdorff`` did.

    Importing a submodule binds it as an attribute of its package; the
    ``hausdorff`` submodule shares its name with the public function, so
    without this, ``pcsel.hausdorff`` would become the module as soon as any
    stage imported ``pcsel.hausdorff`` before the function was first asked for.
    """

    def __setattr__(self, name, value):
        if isinstance(value, _ModuleType) and name in _LAZY and _LAZY[name][1] is not None \
                and value.__name__ == f"{__name__}.{_LAZY[name][0]}" and hasattr(value, _LAZY[name][1]):
            value = getattr(value, _LAZY[name][1])
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package
