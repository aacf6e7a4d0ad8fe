"""Opening stages and writing edits without touching the input.

:func:`open_stage` turns every failure into a one-line :class:`StageError`. :class:`EditSession`
collects edits in one layer and writes it atomically:

* ``output=OUT`` (the default way): OUT is a new root layer whose only sublayer is the input
  (relative path) and which copies the input's ``metersPerUnit``, ``upAxis``, ``defaultPrim`` and
  time metadata; the edits are its own opinions. The input file is not opened for writing.
* ``in_place=True`` (explicit opt-in): the edits go into the input's root layer, which is
  rewritten through a temporary file in the same directory and :func:`os.replace`.

Asset paths authored in the edit layer are made relative to the layer's final directory
(:meth:`EditSession.asset_path`).
"""

from __future__ import annotations

import os
from pathlib import Path

from radiosity.atomic import atomic_path

from ..errors import StageError, UsdGonioError

__all__ = ["StageError", "LightError", "USD_SUFFIXES", "open_stage", "EditSession", "read_time",
           "bad_xform_op"]

#: File extensions the USD file formats of usd-core write.
USD_SUFFIXES = (".usda", ".usdc", ".usd")
_COPIED_METADATA = ("metersPerUnit", "upAxis", "timeCodesPerSecond", "framesPerSecond",
                    "startTimeCode", "endTimeCode", "fallbackPrimTypes")


class LightError(UsdGonioError):
    """A light that cannot be authored or read (message names the prim and the problem)."""


def _tf_message(exc: Exception) -> str:
    text = str(exc)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    # Tf errors look like "Error in 'pxrInternal...' at line N in file F : 'message'"
    for line in lines:
        if " : " in line:
            return line.split(" : ", 1)[1].strip().strip("'")
    return lines[-1] if lines else type(exc).__name__


def open_stage(path: str | os.PathLike, load_all: bool = True):
    """Open the USD stage at ``path``; :class:`StageError` (one line) if it cannot be opened."""
    from pxr import Tf, Usd

    p = Path(path)
    if not p.exists():
        raise StageError(f"{p}: no such file")
    if p.is_dir():
        raise StageError(f"{p}: is a directory, not a stage")
    try:
        stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll if load_all else Usd.Stage.LoadNone)
    except Tf.ErrorException as exc:
        raise StageError(f"{p}: cannot open stage: {_tf_message(exc)}") from None
    if stage is None:
        raise StageError(f"{p}: cannot open stage")
    return stage


def read_time(stage, time=None):
    """The ``Usd.TimeCode`` a stage's attributes are read at.

    ``time`` — a number or a ``Usd.TimeCode`` — when given; otherwise the stage's
    ``startTimeCode`` (USD's fallback 0 when unauthored). Reading at a numeric time rather than
    the default time means an attribute that has only time samples (an animated or cached mesh's
    ``points``) resolves to its sample there instead of to nothing; attributes without samples
    give their default value either way. NaN stands for USD's default time (it is
    ``Usd.TimeCode.Default().GetValue()``).
    """
    from pxr import Usd

    if time is None:
        return Usd.TimeCode(stage.GetStartTimeCode())
    if isinstance(time, Usd.TimeCode):
        return time
    value = float(time)
    if value != value:
        return Usd.TimeCode.Default()
    if value in (float("inf"), float("-inf")):
        raise StageError(f"time code {time!r} is not a finite number")
    return Usd.TimeCode(value)


def bad_xform_op(prim, time) -> str:
    """``"<prim>.<xformOp> = <value>"`` of the first transform op holding NaN or infinity on
    ``prim`` or an ancestor, for a one-line error (``"its transform"`` when none is found)."""
    import math

    from pxr import UsdGeom

    while prim and not prim.IsPseudoRoot():
        xformable = UsdGeom.Xformable(prim)
        if xformable:
            for op in xformable.GetOrderedXformOps():
                value = op.Get(time)
                flat = str(value).replace("(", " ").replace(")", " ").replace(",", " ").split()
                try:
                    finite = all(math.isfinite(float(x)) for x in flat)
                except ValueError:
                    finite = True
                if value is not None and not finite:
                    shown = " ".join(str(value).split())
                    return f"{prim.GetPath()}.{op.GetOpName()} = {shown[:60]}"
        prim = prim.GetParent()
    return "its transform"


class EditSession:
    """Edits of a stage that end up in a new layer (``output``) or in the input (``in_place``).

    >>> with EditSession("scene.usda", output="scene.lit.usda") as session:   # doctest: +SKIP
    ...     prim = session.stage.DefinePrim("/World/Lights/L1", "SphereLight")

    ``session.stage`` is the composed stage whose edit target is the edit layer; leaving the
    ``with`` block without an exception writes the file atomically, an exception writes nothing.
    """

    def __init__(self, input_path: str | os.PathLike, output: str | os.PathLike | None = None,
                 in_place: bool = False):
        from ..fileio import ensure_not_input, prepare_output_path

        self.input_path = Path(input_path)
        if in_place == (output is not None):
            raise StageError(f"{self.input_path}: give either an output file or in-place editing")
        self.in_place = in_place
        self.output_path = self.input_path if in_place else Path(output)
        if not in_place:
            ensure_not_input(self.output_path, self.input_path)
        if self.output_path.suffix.lower() not in USD_SUFFIXES:
            raise StageError(f"{self.output_path}: not a USD file name "
                             f"(use one of {', '.join(USD_SUFFIXES)})")
        self._source = open_stage(self.input_path)
        if not in_place:
            prepare_output_path(self.output_path)
        self.stage = None
        self.layer = None

    # ------------------------------------------------------------------------ life cycle
    def __enter__(self) -> "EditSession":
        from pxr import Sdf, Usd

        if self.in_place:
            self.stage = self._source
            self.layer = self.stage.GetRootLayer()
        else:
            src_root = self._source.GetRootLayer()
            self.layer = Sdf.Layer.CreateAnonymous(".usda")
            self.layer.subLayerPaths.append(str(self.input_path.resolve()))
            for key in _COPIED_METADATA:
                if src_root.pseudoRoot.HasInfo(key):
                    self.layer.pseudoRoot.SetInfo(key, src_root.pseudoRoot.GetInfo(key))
            if src_root.defaultPrim:
                self.layer.defaultPrim = src_root.defaultPrim
            self.stage = Usd.Stage.Open(self.layer)
        self.stage.SetEditTarget(Usd.EditTarget(self.layer))
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self._write()
        return False

    # ----------------------------------------------------------------------------- paths
    @property
    def anchor_dir(self) -> Path:
        """Directory the edit layer will live in (relative asset paths start there)."""
        return self.output_path.resolve().parent

    def asset_path(self, file: str | os.PathLike) -> str:
        """``file`` (an existing path) as an asset path relative to the edit layer, ``./``-style."""
        rel = os.path.relpath(Path(file).resolve(), self.anchor_dir).replace(os.sep, "/")
        return rel if rel.startswith("../") else f"./{rel}"

    # ----------------------------------------------------------------------------- write
    def _write(self) -> None:
        from pxr import Sdf

        target = self.output_path
        layer = self.layer
        if not self.in_place:  # a detached copy, so the live stage does not recompose
            rel = os.path.relpath(self.input_path.resolve(), self.anchor_dir).replace(os.sep, "/")
            layer = Sdf.Layer.CreateAnonymous(".usda")
            layer.TransferContent(self.layer)
            layer.subLayerPaths[0] = rel if rel.startswith("../") else f"./{rel}"

        try:
            with atomic_path(target, error=StageError) as tmp:
                if not layer.Export(str(tmp)):
                    raise StageError(f"{target}: cannot write")
        except OSError as exc:
            raise StageError(f"{target}: cannot write: {exc.strerror or exc}") from None
        cached = Sdf.Layer.Find(str(target))
        if cached is not None and cached is not self.layer:
            cached.Reload(force=True)
