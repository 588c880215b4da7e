"""VTK time series through meshio: one .vtu per frame, a .pvd collection for ParaView.

Each frame has one polyline cell per thread (spider point first, then the
thread's nodes outwards) and one vertex cell for the spider; point data hold
velocity (m/s), charge (C), each active term's force (N), curvature (1/m) and
tension (N); cell data the thread index (-1 for the spider); field data the
simulated time ``TimeValue`` (s), the array VTK readers take as the time of a
data set. meshio's VTU writer leaves field data out, so the writer adds it to
the file meshio wrote. Frames and the .pvd file are replaced atomically and
the .pvd is rewritten after every frame, so ParaView can open a run still in
progress.
"""

from __future__ import annotations

import os
import re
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


def edge_tension(scene, x: np.ndarray) -> np.ndarray:
    """Axial force EA (|e|/|e_rest| - 1) of every edge (N), EA = Y pi r^2."""
    th = scene.case["threads"]
    EA = th["youngs_modulus"] * np.pi * th["radius"] ** 2
    e = x[scene.edge_nodes[:, 1]] - x[scene.edge_nodes[:, 0]]
    return EA * (np.linalg.norm(e, axis=1) / scene.rest_length - 1.0)


def node_tension(scene, x: np.ndarray) -> np.ndarray:
    """Tension at the nodes (N): the mean over the edges that meet there (n_t of them at the spider)."""
    ends = scene.edge_nodes.ravel()
    total = np.bincount(ends, weights=np.repeat(edge_tension(scene, x), 2), minlength=scene.n_nodes)
    return total / np.maximum(np.bincount(ends, minlength=scene.n_nodes), 1)


def node_curvature(scene, x: np.ndarray) -> np.ndarray:
    """Discrete curvature |kb|/l_i (1/m) at internal thread nodes, kb = 2 te x tf/(1 + te.tf).

    l_i is the node's Voronoi length; the spider and the tips carry no bending
    stencil and get zero.
    """
    x0, x1, x2 = (x[scene.bend_nodes[:, k]] for k in range(3))
    te = (x1 - x0) / np.linalg.norm(x1 - x0, axis=1, keepdims=True)
    tf = (x2 - x1) / np.linalg.norm(x2 - x1, axis=1, keepdims=True)
    chi = np.maximum(1.0 + np.einsum("ij,ij->i", te, tf), np.finfo(float).tiny)
    kb = 2.0 * np.cross(te, tf) / chi[:, None]
    curvature = np.zeros(scene.n_nodes)
    middle = scene.bend_nodes[:, 1]
    curvature[middle] = np.linalg.norm(kb, axis=1) / scene.voronoi_length[middle]
    return curvature


def frame_mesh(scene, q, v, time, point_data=None) -> meshio.Mesh:
    """The mesh of one frame: positions (m), point, cell and field data (see the module docstring)."""
    points = scene.positions(q).copy()
    data = {
        "velocity": scene.positions(v).copy(),
        "charge": scene.charge.copy(),
    }
    data.update(point_data or {})
    data["curvature"] = node_curvature(scene, points)
    data["tension"] = node_tension(scene, points)
    cells = [("vertex", np.array([[0]])), ("polyline", thread_cells(scene))]
    cell_data = {"thread": [np.array([-1]), np.arange(scene.n_threads)]}
    return meshio.Mesh(points, cells, point_data=data, cell_data=cell_data,
                       field_data={"TimeValue": np.array([float(time)])})


def field_data_xml(field_data: dict) -> bytes:
    """A VTK XML ``<FieldData>`` element (ASCII arrays, full precision) for 1-D float arrays."""
    arrays = "".join(
        f'<DataArray type="Float64" Name={quoteattr(name)} NumberOfTuples="{np.size(value)}" '
        f'format="ascii">{" ".join(repr(float(x)) for x in np.ravel(value))}</DataArray>\n'
        for name, value in field_data.items())
    return f"<FieldData>\n{arrays}</FieldData>\n".encode()


def write_frame(path: Path, mesh: meshio.Mesh) -> None:
    """Write ``mesh`` as a .vtu through meshio, add its field data, and rename it into place."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.vtu")
    meshio.write(tmp, mesh, file_format="vtu")
    if mesh.field_data:
        text = tmp.read_bytes()
        at = re.search(rb"<UnstructuredGrid[^>]*>\s*", text).end()
        tmp.write_bytes(text[:at] + field_data_xml(mesh.field_data) + text[at:])
    os.replace(tmp, path)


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
        write_frame(path, frame_mesh(scene, q, v, time, point_data))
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
