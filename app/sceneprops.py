"""A playback frame's scene-node changes in fewer, cheaper viser messages.

viser 1.1 queues one ``SceneNodeUpdateMessage`` per property assignment and casts every assigned
value against the props' type hints (``typing`` subscripts built per call), and its pose setters
compare with ``np.allclose``. A playback frame of the dashboard assigns about a dozen properties
(car pose, tyres, rims, friction circles, force arrows, torque bars), so that machinery was half
of ``Session.render``'s own time (a cProfile probe of 2026-12-24 on the 2-core ``vm``: viser's
``props_setattr`` 0.43 s of the frames' 0.84 s), and each message is serialised again by viser's
event-loop thread, which shares the GIL with the frame. ``benchmarks/dashboard.py`` measures the
scene update against viser's setters in the same run (docs/benchmarks.md, dashboard section).

:func:`set_props` assigns several array properties of one node and queues **one** update message
carrying all of them; :func:`set_pose` moves a node with viser's own messages but scalar
arithmetic. Both leave the server-side state exactly as viser's setters do (same values, same
dtypes, same skipping of unchanged values), and a browser applies the merged message as the
separate ones (viser's client applies each entry of ``updates`` in turn).
``tests/test_sceneprops.py`` checks both against viser's setters, on the server and on the wire.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

_CAST: dict[tuple[type, str], Any] = {}  # (props class, field) -> "color" or the numpy dtype


def _cast_mode(props: Any, handle: Any, name: str) -> Any:
    key = (type(props), name)
    mode = _CAST.get(key)
    if mode is None:
        import numpy.typing as npt

        hints = handle._prop_hints
        if name not in hints:
            raise AttributeError(f"{type(handle).__name__} has no property {name!r}")
        hint = hints[name]
        floats = {np.float16: npt.NDArray[np.float16], np.float32: npt.NDArray[np.float32],
                  np.float64: npt.NDArray[np.float64]}
        arrays = [*floats.values(), npt.NDArray[np.uint8], npt.NDArray[np.uint32]]
        if hint == npt.NDArray[np.uint8] and "color" in name:
            mode = "color"
        elif hint in floats.values():
            mode = np.dtype(next(dt for dt, h in floats.items() if h == hint))
        elif hint in arrays or any(a in getattr(hint, "__args__", ()) for a in arrays):
            mode = "as-is"  # viser casts nothing (e.g. Optional[NDArray]); the current dtype is kept below
        else:
            raise TypeError(f"{type(handle).__name__}.{name} is not an array property "
                            f"(set_props takes arrays only; assign it as usual)")
        _CAST[key] = mode
    return mode


def set_props(handle: Any, **values: Any) -> bool:
    """Assign array properties of one scene node and queue one update message for all of them.

    Equivalent to ``handle.name = value`` for each item (viser's cast: float arrays to the field's
    dtype, colours to uint8; an unchanged value is skipped), but queues a single
    ``SceneNodeUpdateMessage`` with every changed property instead of one per property.

    Parameters
    ----------
    handle : viser scene-node handle (``add_line_segments``, ``add_batched_meshes_simple``, ...).
    **values : array-like per property name (``points=..., colors=...``).

    Returns
    -------
    bool
        Whether anything changed (and a message was queued).

    Raises
    ------
    RuntimeError
        The node has been removed (as viser's setters).
    AttributeError, TypeError
        An unknown property, or one that is not an array (use the plain assignment).
    """
    from viser import _messages
    from viser._assignable_props_api import colors_to_uint8

    impl = handle._impl
    if impl.removed:
        raise RuntimeError(f"Cannot assign to {', '.join(values)} on a removed {type(handle).__name__}.")
    props = impl.props
    updates: dict[str, np.ndarray] = {}
    for name, value in values.items():
        mode = _cast_mode(props, handle, name)
        if mode == "color":
            v = colors_to_uint8(np.asarray(value))
        elif mode == "as-is":
            if not isinstance(value, np.ndarray):
                raise TypeError(f"set_props: {name} must be a numpy array, got {type(value).__name__}")
            v = value
        else:
            v = np.asarray(value).astype(mode)
        current = getattr(props, name)
        if isinstance(current, np.ndarray):
            if v.dtype != current.dtype:
                v = v.astype(current.dtype)
            if np.array_equal(current, v):
                continue
            if v.shape == current.shape:
                current[:] = v
            else:
                setattr(props, name, v.copy())
        else:  # pragma: no cover - array fields always hold arrays in viser 1.1
            setattr(props, name, v.copy())
        updates[name] = v.copy()  # the wire's own copy (viser's setters do the same)
    if not updates:
        return False
    impl.api._queue_scene_message(_messages.SceneNodeUpdateMessage(impl.name, updates))
    for name in updates:
        handle._on_prop_assigned(name)
    return True


def _close(a: tuple[float, ...], b: np.ndarray) -> bool:
    # np.allclose(a, b): |a - b| <= 1e-8 + 1e-5 |b|, elementwise
    return all(abs(x - float(y)) <= 1e-8 + 1e-5 * abs(float(y)) for x, y in zip(a, b))


def set_pose(handle: Any, position: Any = None, wxyz: Any = None) -> None:
    """Move a scene node: the same state and messages as viser's ``position`` and ``wxyz`` setters.

    ``position`` (3 values) and ``wxyz`` (a unit quaternion, 4 values) are optional; each one that
    differs from the node's current value (``np.allclose``'s tolerances, as viser) is stored and
    sent as viser's ``SetPositionMessage`` / ``SetOrientationMessage``. A non-finite value or a
    wrong length is refused (ValueError) before anything changes.
    """
    from viser import _messages

    impl = handle._impl
    if impl.removed:
        raise RuntimeError(f"Cannot move a removed {type(handle).__name__}.")
    new = []
    for value, n, current, make in ((position, 3, impl.position, _messages.SetPositionMessage),
                                    (wxyz, 4, impl.wxyz, _messages.SetOrientationMessage)):
        if value is None:
            continue
        v = tuple(float(x) for x in (value.tolist() if isinstance(value, np.ndarray) else value))
        if len(v) != n or not all(math.isfinite(x) for x in v):
            raise ValueError(f"set_pose: expected {n} finite values, got {value!r}")
        if not _close(v, current):
            new.append((v, current, make))
    for v, current, make in new:
        current[:] = v
        impl.api._queue_scene_message(make(impl.name, v))
