"""VTK time series through meshio: one .vtu per frame, a .pvd collection for ParaView.

Each frame has one polyline cell per thread (spider point first, then the
thread's nodes outwards) and one vertex cell for the spider; point data hold
velocity, charge and each active term's force; cell data the thread index
(-1 for the spider); field data the simulated time. The .pvd file is
rewritten after every frame, so ParaView can open a run still in progress.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from .files import write_atomic

VTK_POLY_LINE = 4


def register_polyline() -> None:
    """Teach meshio to write the VTK poly-line cell (type 4), which it leaves out by default."""
    from meshio import _mesh, _vtk_common

    _vtk_common.meshio_to_vtk_type.setdefault("polyline", VTK_POLY_LINE)
    _mesh.topological_dimension.setdefault("polyline", 1)


register_polyline()


def read_frame(path) -> meshio.Mesh:
    """Read a frame with meshio, poly-lines included.

    meshio reads cells of varying length only for a few types; the poly-lines
    are read through that path and renamed back to "polyline".
    """
    from meshio import CellBlock, _vtk_common

    table = _vtk_common.vtk_to_meshio_type
    saved = table.get(VTK_POLY_LINE)
    table[VTK_POLY_LINE] = "VTK_LAGRANGE_CURVE"
    try:
        mesh = meshio.read(path)
    finally:
        if saved is None:
            table.pop(VTK_POLY_LINE, None)
        else:
            table[VTK_POLY_LINE] = saved
    mesh.cells = [CellBlock("polyline", block.data) if block.type == "VTK_LAGRANGE_CURVE" else block
                  for block in mesh.cells]
    return mesh


def thread_cells(scene) -> np.ndarray:
    """(n_threads, N_t + 1) point indices: the spider, then each thread's nodes."""
    return np.stack([scene.thread_nodes(j) for j in range(scene.n_threads)])


def frame_mesh(scene, q, v, time, point_data=None) -> meshio.Mesh:
    points = scene.positions(q).copy()
    data = {
        "velocity": scene.positions(v).copy(),
        "charge": scene.charge.copy(),
    }
    data.update(point_data or {})
    cells = [("vertex", np.array([[0]])), ("polyline", thread_cells(scene))]
    cell_data = {"thread": [np.array([-1]), np.arange(scene.n_threads)]}
    return meshio.Mesh(points, cells, point_data=data, cell_data=cell_data,
                       field_data={"TimeValue": np.array([time])})


class SeriesWriter:
    """Frames ``frames/frame_NNNNNN.vtu`` and the collection ``<name>.pvd``."""

    def __init__(self, directory: Path, name: str = "threads"):
        self.directory = Path(directory)
        self.frames_dir = self.directory / "frames"
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        self.pvd = self.directory / f"{name}.pvd"
        self.entries: list[tuple[float, str]] = []

    def write(self, scene, q, v, time, point_data=None) -> Path:
        index = len(self.entries)
        path = self.frames_dir / f"frame_{index:06d}.vtu"
        meshio.write(path, frame_mesh(scene, q, v, time, point_data), file_format="vtu")
        self.entries.append((float(time), f"frames/{path.name}"))
        self.write_collection()
        return path

    def restore(self, entries: list[tuple[float, str]]) -> None:
        self.entries = list(entries)

    def write_collection(self) -> None:
        lines = ['<?xml version="1.0"?>',
                 '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
                 "  <Collection>"]
        lines += [f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
                  for t, f in self.entries]
        lines += ["  </Collection>", "</VTKFile>", ""]
        write_atomic(self.pvd, "\n".join(lines))


def read_collection(pvd: Path) -> list[tuple[float, Path]]:
    """(time, frame path) pairs of a .pvd file."""
    import xml.etree.ElementTree as ET

    root = ET.parse(pvd).getroot()
    return [(float(d.get("timestep")), Path(pvd).parent / d.get("file")) for d in root.iter("DataSet")]
