"""XDMF 3 + HDF5 particle output: one HDF5 file for all frames, one XDMF temporal index.

Layout written by :class:`XdmfParticleWriter` in ``out_dir``::

    particles.h5   /frames/000017/position   (n, 3) float64   [m]
                   /frames/000017/<name>     (n,) or (n, k)   any attribute
                   group attributes: step (int64), time (float64, [s]), n (int64)
    particles.xmf  XDMF 3.0, Domain > Grid(Collection, Temporal) > one Grid(Collection,
                   Spatial) per frame holding its Time and one Uniform grid
                   (Polyvertex topology, XYZ geometry, Node-centred attributes as
                   HDF DataItems into particles.h5); a 0-particle frame's
                   collection holds the Time and no grid

Crash/concurrency safety: the HDF5 file is opened in append mode, written,
flushed and closed for every frame (so another process such as ParaView can
open it between frames), and only afterwards is the ``.xmf`` index rewritten
atomically (temporary file + :func:`os.replace`). The index therefore never
references data that is not on disk, and is never half written.

Empty frames (0 particles), why the per-frame spatial collection: no Uniform
grid with zero points is read by every XDMF reader of ParaView 5.11. Inline
``Format="XML"`` DataItems with no text abort the whole process in both XDMF 3
readers (``Xdmf3ReaderS``/``Xdmf3ReaderT``, also what ``OpenDataFile`` picks:
"'Content' not found in generateHeavyControllers"); with a blank text, or as
references to zero-length HDF5 datasets, the XDMF 3 readers return 0 points
but the legacy ``XDMFReader`` (xdmf2, also ``vtkXdmfReader`` of the PyPI
``vtk`` wheel) fails the pipeline ("Error in Update() of Geometry"); without a
Geometry the legacy reader segfaults. An empty spatial collection carrying the
Time is read by all of them as 0 points, but only if every frame of the
temporal collection is such a collection (a mix of Uniform grids and
collections makes ``Xdmf3ReaderT`` and the legacy reader return 0 points for
every frame). So every frame is one, and readers output a multiblock data set
with one block (or none for an empty frame). tests/test_paraview.py checks
this in pvpython, reader by reader. The HDF5 file keeps zero-length datasets
for empty frames, so it stays uniform. With ``empty_frames="skip"`` such
frames are left out of the index instead (data still written to HDF5). See
:data:`EMPTY_FRAME_TREATMENT`.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from pdem.io._common import Writer, atomic_write_text, check_fields, open_h5

__all__ = ["XdmfParticleWriter", "xdmf_number_type", "EMPTY_FRAME_TREATMENT", "list_frames"]

EMPTY_FRAME_TREATMENT = (
    "0-particle frames: zero-length HDF5 datasets are written; in the XDMF index every frame "
    "is a spatial collection with its Time, holding the frame's grid, or no grid for a "
    "0-particle frame (empty_frames='inline', default), which is omitted with "
    "empty_frames='skip'"
)

_NUMBER_TYPES = {
    ("f", 4): ("Float", 4),
    ("f", 8): ("Float", 8),
    ("i", 1): ("Char", 1),
    ("i", 2): ("Short", 2),
    ("i", 4): ("Int", 4),
    ("i", 8): ("Int", 8),
    ("u", 1): ("UChar", 1),
    ("u", 2): ("UShort", 2),
    ("u", 4): ("UInt", 4),
    ("u", 8): ("UInt", 8),
}


def xdmf_number_type(dtype) -> tuple[str, int]:
    """Map a numpy dtype to XDMF ``(NumberType, Precision)``.

    E.g. float64 -> ("Float", 8), int32 -> ("Int", 4), int64 -> ("Int", 8),
    uint8 -> ("UChar", 1). Raises TypeError for unsupported dtypes.
    """
    dt = np.dtype(dtype)
    try:
        return _NUMBER_TYPES[(dt.kind, dt.itemsize)]
    except KeyError:
        raise TypeError(f"no XDMF number type for dtype {dt}") from None


def _attribute_type(shape: tuple[int, ...]) -> str:
    """XDMF AttributeType for an array of ``shape`` (n,) / (n,3) / (n,6) / (n,9) / (n,k)."""
    if len(shape) == 1:
        return "Scalar"
    k = shape[1]
    return {1: "Scalar", 3: "Vector", 6: "Tensor6", 9: "Tensor"}.get(k, "Matrix")


def list_frames(source) -> list[dict]:
    """The frames of a ``particles.h5`` in step order: ``[{"step", "time", "n", "group"}, ...]``.

    ``source`` is a path or an open :class:`h5py.File`. The order is that of the integer step
    (the group's ``step`` attribute, or its name read as an integer), never that of the group
    names as text: ``/frames/1000000`` (7 digits, from step 10**6 on) sorts before
    ``/frames/999999`` as text. ``time`` [s] and ``n`` come from the group's attributes (``n``
    from the ``position`` dataset where the attribute is missing). A file without frames gives
    an empty list. Every reader of frames (restart, study, sweep, CLI) orders them through this.
    """
    if isinstance(source, (str, Path)):
        with open_h5(Path(source), "r") as h5:
            return list_frames(h5)
    frames = source.get("frames")
    if frames is None:
        return []
    out = []
    for key in frames.keys():
        g = frames[key]
        step = int(g.attrs["step"]) if "step" in g.attrs else int(key)
        n = int(g.attrs["n"]) if "n" in g.attrs else int(g["position"].shape[0])
        out.append({"step": step, "time": float(g.attrs["time"]), "n": n, "group": f"/frames/{key}"})
    out.sort(key=lambda f: f["step"])
    return out


class XdmfParticleWriter(Writer):
    """Write particle frames to ``<basename>.h5`` plus an XDMF 3 temporal index ``<basename>.xmf``.

    Parameters
    ----------
    out_dir : Path
        Output directory (created if missing).
    basename : str
        File stem; data go to ``<basename>.h5``, the index to ``<basename>.xmf``.
    empty_frames : {"inline", "skip"}
        How a 0-particle frame appears in the ``.xmf`` (see module docstring):
        ``"inline"`` (default) as a spatial collection with its Time and no grid,
        ``"skip"`` not at all. The HDF5 group is written in both cases.
    append_after_time : float or None
        ``None`` (default): start fresh, deleting an existing ``.h5``/``.xmf``
        pair. A float ``t`` [s]: restart mode; keep the existing frames whose
        time is strictly less than ``t``, delete the others from the HDF5 file
        and rewrite the index, then continue appending. If no HDF5 file exists
        yet, this behaves like a fresh start.

    Notes
    -----
    Writing a step that already exists replaces that frame. HDF5 does not
    reclaim the space of deleted frames (use ``h5repack`` to compact).
    """

    def __init__(self, out_dir: Path, basename: str = "particles", append_after_time: float | None = None,
                 empty_frames: str = "inline"):
        if empty_frames not in ("inline", "skip"):
            raise ValueError("empty_frames must be 'inline' or 'skip'")
        self.empty_frames = empty_frames
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.basename = basename
        self.h5_path = self.out_dir / f"{basename}.h5"
        self.xmf_path = self.out_dir / f"{basename}.xmf"
        # Each frame: dict(step, time, n, group, fields={name: (shape, dtype)})
        self._frames: list[dict] = []
        if append_after_time is None or not self.h5_path.exists():
            for p in (self.h5_path, self.xmf_path):
                if p.exists():
                    p.unlink()
        else:
            self._load_existing(float(append_after_time))
            self._write_index()

    # ------------------------------------------------------------------ public
    @property
    def frames(self) -> list[tuple[int, float, int]]:
        """List of ``(step, time [s], n_particles)`` of the frames kept in the HDF5 file, in index order."""
        return [(f["step"], f["time"], f["n"]) for f in self._frames]

    def write_frame(self, step: int, time: float, fields: dict[str, np.ndarray]) -> None:
        """Append one frame: write the HDF5 datasets, close the file, then rewrite the index atomically.

        ``fields`` must hold ``position`` (n, 3) [m]; every other entry is a
        point attribute of shape (n,) (Scalar) or (n, 3) (Vector), (n, 6)
        (Tensor6), (n, 9) (Tensor), other (n, k) (Matrix). Typical entries:
        ``id`` int64, ``type`` int32, ``radius`` [m], ``mass`` [kg], ``v``
        [m/s], ``omega`` [rad/s], ``f`` [N], ``rank`` int32. Dtypes are kept.
        """
        step = int(step)
        time = float(time)
        n, arrays = check_fields(fields)
        group = f"/frames/{step:06d}"
        with open_h5(self.h5_path, "a") as h5:
            if group in h5:
                del h5[group]
            # creation order kept, so that a restart re-reads the fields in the order written
            # and rewrites the very same index
            g = h5.create_group(group, track_order=True)
            g.attrs["step"] = np.int64(step)
            g.attrs["time"] = np.float64(time)
            g.attrs["n"] = np.int64(n)
            for name, a in arrays.items():
                g.create_dataset(name, data=a)
            h5.flush()
        info = {
            "step": step,
            "time": time,
            "n": n,
            "group": group,
            "fields": {name: (a.shape, a.dtype) for name, a in arrays.items()},
        }
        self._frames = [f for f in self._frames if f["group"] != group]
        self._frames.append(info)
        self._frames.sort(key=lambda f: f["step"])  # the index in step order, as list_frames
        self._write_index()

    # ----------------------------------------------------------------- private
    def _load_existing(self, t_cut: float) -> None:
        """Read frame metadata from an existing HDF5 file, dropping frames with time >= ``t_cut``."""
        kept = []
        with open_h5(self.h5_path, "a") as h5:
            for fr in list_frames(h5):
                g = h5[fr["group"]]
                if not fr["time"] < t_cut:
                    del h5[fr["group"]]
                    continue
                flds = {}
                order = ["position"] + [k for k in g.keys() if k != "position"]
                for name in order:
                    if name in g:
                        flds[name] = (tuple(g[name].shape), g[name].dtype)
                kept.append(dict(fr, fields=flds))
            h5.flush()
        self._frames = kept

    def _data_item(self, frame: dict, name: str, shape, dtype, indent: str) -> str:
        nt, prec = xdmf_number_type(dtype)
        dims = " ".join(str(d) for d in shape)
        ref = f"{self.h5_path.name}:{frame['group']}/{name}"
        return (
            f'{indent}<DataItem Dimensions="{dims}" NumberType="{nt}" '
            f'Precision="{prec}" Format="HDF">{_xml_text(ref)}</DataItem>\n'
        )

    def _uniform_grid(self, fr: dict, ind: str) -> list[str]:
        """XML lines of the Uniform grid of a non-empty frame ``fr`` (no Time: its collection has it)."""
        parts = [f'{ind}<Grid Name={quoteattr(self.basename)} GridType="Uniform">\n',
                 f'{ind}  <Topology TopologyType="Polyvertex" NumberOfElements="{fr["n"]}" '
                 f'NodesPerElement="1"/>\n',
                 f'{ind}  <Geometry GeometryType="XYZ">\n']
        shape, dtype = fr["fields"]["position"]
        parts.append(self._data_item(fr, "position", shape, dtype, ind + "    "))
        parts.append(f"{ind}  </Geometry>\n")
        for name, (shape, dtype) in fr["fields"].items():
            if name == "position":
                continue
            parts.append(f'{ind}  <Attribute Name={quoteattr(name)} '
                         f'AttributeType="{_attribute_type(shape)}" Center="Node">\n')
            parts.append(self._data_item(fr, name, shape, dtype, ind + "    "))
            parts.append(f"{ind}  </Attribute>\n")
        parts.append(f"{ind}</Grid>\n")
        return parts

    def _write_index(self) -> None:
        parts = [
            '<?xml version="1.0" encoding="utf-8"?>\n',
            '<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n',
            '<Xdmf Version="3.0" xmlns:xi="http://www.w3.org/2001/XInclude">\n',
            "  <Domain>\n",
            f'    <Grid Name={quoteattr(self.basename)} GridType="Collection" CollectionType="Temporal">\n',
        ]
        for fr in self._frames:
            if fr["n"] == 0 and self.empty_frames == "skip":
                continue
            ind = " " * 6
            parts.append(f'{ind}<Grid Name="step_{fr["step"]:06d}" GridType="Collection" '
                         f'CollectionType="Spatial">\n')
            parts.append(f'{ind}  <Time Value="{fr["time"]!r}"/>\n')
            if fr["n"] > 0:
                parts += self._uniform_grid(fr, ind + "  ")
            parts.append(f"{ind}</Grid>\n")
        parts += ["    </Grid>\n", "  </Domain>\n", "</Xdmf>\n"]
        atomic_write_text(self.xmf_path, "".join(parts))


def _xml_text(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
