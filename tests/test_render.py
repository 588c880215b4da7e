"""VTK series for ParaView and off-screen pictures: what is written reads back, pictures are drawn.

One tiny run (2 threads x 8 nodes, 5 cm, 0.05 s, tip charge in the Morley
field) made with ``gossamer run --render`` serves every test that needs a run.
"""

import os
import subprocess
import sys

import meshio
import numpy as np
import pytest
from PIL import Image

from gossamer.core.case import case_from_dict
from gossamer.io.vtk import SeriesWriter, frame_mesh, read_collection, read_frame
from gossamer.apps.render import (ANIMATION_SIZE, CONE_SIZE, MODEL_BOX, SNAPSHOT_SIZE, RenderError, find_ffmpeg,
                             length_text, nice, render_run, time_label)
from gossamer.core.scene import build_scene
from tiny import tiny_case

TINY = tiny_case(nodes=8, every=0.005)
N_POINTS = 2 * 8 + 1
TIP_TIMES = ("0.00202", "0.0222", "0.122", "0.422")  # the paper's tip-charge snapshot times, s


def gossamer(*args):
    return subprocess.run([sys.executable, "-m", "gossamer.apps.cli", *args], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYVISTA_OFF_SCREEN": "true"})


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A tiny run rendered at its end by ``gossamer run --render``."""
    base = tmp_path_factory.mktemp("render")
    case = base / "tiny.toml"
    case.write_text(TINY)
    out = base / "run"
    result = gossamer("run", str(case), "--out", str(out), "--quiet", "--render")
    assert result.returncode == 0, result.stderr
    return out


def picture(path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


def differing_fraction(image, background=(255, 255, 255)) -> float:
    """Share of pixels that differ from the white background by more than anti-aliasing noise."""
    return float(np.mean(np.abs(image.astype(int) - background).max(axis=2) > 10))


def coloured_fraction(image) -> float:
    """Share of the threads' part of the picture (MODEL_BOX) in colour-map colours: pixels whose
    channels spread by more than 20. Text, scale bar and spider are grey or black (spread 0, a few
    units where anti-aliased) and do not count."""
    h, w = image.shape[:2]
    x0, x1, y0, y1 = MODEL_BOX
    box = image[int((1 - y1) * h):int((1 - y0) * h), int(x0 * w):int(x1 * w)].astype(int)
    return float(np.mean(box.max(axis=2) - box.min(axis=2) > 20))


# At the start the two threads, 100 um apart, overlap in one 3 px wide tube that covers 0.6 % of
# the box (spread threads about 1 %); a third of that means tubes are drawn (an empty scene gives 0).
MIN_COLOURED = 0.002
# Labels, colour bar and scale bar alone cover about 1 %; threads and spider add to that.
MIN_DIFFERING = 0.01


def test_run_render_writes_snapshots_strip_cone_and_animation_into_the_run(run_dir):
    names = [f"snapshot_{t}s.png" for t in TIP_TIMES]
    for name in names + ["unfolding.png", "cone.png", "animation.gif"]:
        assert (run_dir / name).is_file(), name
    for name in names:
        image = picture(run_dir / name)
        assert image.shape[1::-1] == SNAPSHOT_SIZE
        assert differing_fraction(image) > MIN_DIFFERING and coloured_fraction(image) > MIN_COLOURED, name
    strip = picture(run_dir / "unfolding.png")
    assert strip.shape[1::-1] == (4 * SNAPSHOT_SIZE[0] + 3 * 8, SNAPSHOT_SIZE[1])
    # The strip is the snapshots side by side, in time order.
    first = picture(run_dir / names[0])
    assert np.array_equal(strip[:, :SNAPSHOT_SIZE[0]], first)
    cone = picture(run_dir / "cone.png")
    assert cone.shape[1::-1] == CONE_SIZE
    assert differing_fraction(cone) > MIN_DIFFERING and coloured_fraction(cone) > MIN_COLOURED
    # 0.122 s and 0.422 s lie beyond the 0.05 s run: both show its last frame.
    assert np.array_equal(picture(run_dir / names[2])[200:], picture(run_dir / names[3])[200:])


def test_animation_has_one_picture_per_vtk_frame(run_dir):
    frames = read_collection(run_dir / "threads.pvd")
    gif = Image.open(run_dir / "animation.gif")
    assert gif.n_frames == len(frames) >= 5
    assert gif.size == ANIMATION_SIZE
    pictures = []
    for k in (0, gif.n_frames - 1):
        gif.seek(k)
        pictures.append(np.asarray(gif.convert("RGB")))
        assert differing_fraction(pictures[-1]) > MIN_DIFFERING
        assert coloured_fraction(pictures[-1]) > MIN_COLOURED
    assert not np.array_equal(*pictures)  # the threads move


def test_series_reads_back_with_meshio_and_pyvista(run_dir):
    import pyvista as pv

    frames = read_collection(run_dir / "threads.pvd")
    times = [t for t, _ in frames]
    assert times[0] == 0.0 and times[-1] == pytest.approx(0.05, rel=1e-12)
    expected = [[0, *range(1, 9)], [0, *range(9, 17)]]  # both threads start at the spider's point 0
    reader = pv.get_reader(str(run_dir / "threads.pvd"))
    assert reader.time_values == times  # written with repr: exactly the simulated times
    for k in (0, len(frames) // 2, len(frames) - 1):
        t, path = frames[k]
        mesh = read_frame(path)
        assert mesh.points.shape == (N_POINTS, 3)
        assert [b.data.tolist() for b in mesh.cells if b.type == "polyline"] == [expected]
        assert [b.data.tolist() for b in mesh.cells if b.type == "vertex"] == [[[0]]]
        assert mesh.field_data["TimeValue"].tolist() == [t]
        assert [c.tolist() for c in mesh.cell_data["thread"]] == [[-1], [0, 1]]
        assert {"velocity", "charge", "curvature", "tension", "force_gravity", "force_coulomb",
                "force_elastic_rod", "force_rft_drag", "force_electrostatic_lift"} <= set(mesh.point_data)

        reader.set_active_time_value(t)
        grid = reader.read()[0]
        assert grid.n_points == N_POINTS
        assert np.array_equal(grid.points, mesh.points)
        assert grid.cells_dict[pv.CellType.POLY_LINE].tolist() == expected
        assert grid.field_data["TimeValue"].tolist() == [t]
        for name in ("tension", "curvature", "charge", "velocity"):
            assert np.array_equal(grid.point_data[name], mesh.point_data[name]), name
        assert grid.cell_data["thread"].tolist() == [-1, 0, 1]


def scene_and_state(nodes=20, length=0.5):
    case = case_from_dict({"threads": {"count": 2, "nodes": nodes, "length": length}})
    scene = build_scene(case)
    return scene, scene.q0.copy()


def test_tension_is_EA_times_strain_averaged_onto_nodes():
    scene, q = scene_and_state()
    th = scene.case["threads"]
    EA = th["youngs_modulus"] * np.pi * th["radius"] ** 2
    x = scene.positions(q)
    straight = frame_mesh(scene, q, np.zeros_like(q), 0.0)
    assert np.abs(straight.point_data["tension"]).max() < 1e-12 * EA  # rest lengths are the start lengths
    x[:] = x[0] + 1.01 * (x - x[0])  # stretch every edge by 1 %
    stretched = frame_mesh(scene, q, np.zeros_like(q), 0.0).point_data["tension"]
    np.testing.assert_allclose(stretched, 0.01 * EA, rtol=1e-9)
    # Stretch only thread 0's last edge by 2 %: its tip gets 0.02 EA, the node before half of it.
    q = scene.q0.copy()
    x = scene.positions(q)
    tip, before = scene.thread_nodes(0)[-1], scene.thread_nodes(0)[-2]
    x[tip] = x[before] + 1.02 * (x[tip] - x[before])
    tension = frame_mesh(scene, q, np.zeros_like(q), 0.0).point_data["tension"]
    np.testing.assert_allclose(tension[[tip, before]], [0.02 * EA, 0.01 * EA], rtol=1e-9)
    assert np.count_nonzero(np.abs(tension) > 1e-12 * EA) == 2


def test_curvature_of_a_circular_arc_is_one_over_its_radius():
    scene, q = scene_and_state()
    x = scene.positions(q)
    dl = scene.rest_length[1]
    radius = 10 * dl  # turning angle dl/R = 0.1 per node
    for j in range(scene.n_threads):
        nodes = scene.thread_nodes(j)
        angle = np.arange(len(nodes)) * dl / radius
        x[nodes] = x[0] + radius * np.stack([(1 - np.cos(angle)) * (-1) ** j, 0 * angle, np.sin(angle)], axis=1)
    curvature = frame_mesh(scene, q, np.zeros_like(q), 0.0).point_data["curvature"]
    inner = scene.bend_nodes[:, 1]
    # 2 tan(phi/2)/dl with phi = dl/R is (1/R)(1 + phi^2/12 + ...): 1e-3 relative at phi = 0.1.
    np.testing.assert_allclose(curvature[inner], 1.0 / radius, rtol=2e-3)
    assert curvature[0] == 0.0 and np.all(curvature[scene.tip_nodes] == 0.0)


def test_collection_lists_each_frame_as_soon_as_it_is_written(tmp_path):
    import pyvista as pv

    scene, q = scene_and_state(nodes=4, length=0.05)
    writer = SeriesWriter(tmp_path)
    for k, t in enumerate([0.0, 1e-3, 2.5e-3]):
        q[2::3][: scene.n_nodes] += 1e-3
        path = writer.write(scene, q, np.zeros_like(q), t)
        listed = read_collection(tmp_path / "threads.pvd")
        assert [time for time, _ in listed] == [0.0, 1e-3, 2.5e-3][: k + 1]
        assert listed[-1][1] == path and path.is_file()
        assert pv.get_reader(str(tmp_path / "threads.pvd")).time_values == [0.0, 1e-3, 2.5e-3][: k + 1]
        assert meshio.read(path).points.shape == (scene.n_nodes, 3)  # plain meshio reads it too
    assert not list(tmp_path.glob("**/*.tmp*"))  # frames and collection are renamed into place


def test_render_options_times_array_and_tube_scale(run_dir, tmp_path):
    thin = render_run(run_dir, tmp_path / "thin", times=[0.01], array="charge", tube_scale=250,
                      animation=None, cone=False, echo=False)
    thick = render_run(run_dir, tmp_path / "thick", times=[0.01], array="charge", tube_scale=1000,
                       animation=None, cone=False, echo=False)
    assert [p.name for p in thin] == ["snapshot_0.01s.png", "unfolding.png"]
    assert not (run_dir / "snapshot_0.01s.png").exists()  # --out is honoured
    # Four times the radius: the tubes cover clearly more of the picture (not exactly four times:
    # the outline is anti-aliased and the tips are capped).
    assert coloured_fraction(picture(thick[0])) > 2.5 * coloured_fraction(picture(thin[0])) > 0


def test_unknown_array_and_missing_series_are_refused(run_dir, tmp_path):
    with pytest.raises(RenderError, match="no point array 'stress'.*tension"):
        render_run(run_dir, tmp_path, times=[0.01], array="stress", animation=None, cone=False, echo=False)
    from gossamer.apps.cli import parser

    args = parser().parse_args(["render", str(tmp_path)])
    with pytest.raises(RenderError, match="no VTK series"):
        args.func(args)


def test_mp4_is_h264_in_an_mp4_container_with_every_frame(run_dir, tmp_path):
    # The imageio-ffmpeg wheel (a dependency) ships ffmpeg, so MP4 works on a fresh set-up.
    import imageio_ffmpeg

    assert find_ffmpeg() is not None
    written = render_run(run_dir, tmp_path, snapshots=False, cone=False, animation="mp4", echo=False)
    assert written == [tmp_path / "animation.mp4"]
    data = written[0].read_bytes()
    assert data[4:8] == b"ftyp" and b"avc1" in data[:200_000]          # an MP4 file holding H.264 video
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(written[0]))
    assert frames == len(read_collection(run_dir / "threads.pvd"))    # every frame of the run


def test_without_ffmpeg_mp4_is_refused_before_any_picture(run_dir, tmp_path, monkeypatch):
    import gossamer.apps.render as render

    monkeypatch.setattr(render, "find_ffmpeg", lambda: None)
    with pytest.raises(RenderError, match="ffmpeg"):
        render_run(run_dir, tmp_path, snapshots=False, cone=False, animation="mp4", echo=False)
    assert not list(tmp_path.iterdir())


def test_scale_numbers_and_time_labels():
    assert nice(8333.0) == 5000.0 and nice(2.0) == 2.0 and nice(0.0449) == 0.02
    assert nice(3.3, up=True) == 5.0 and nice(5.0, up=True) == 5.0
    assert [length_text(v) for v in (0.1, 1.0, 0.005, 2e-5)] == ["10 cm", "1 m", "5 mm", "20 um"]
    assert time_label(0.0722, 0.0722, 0.43) == "t = 0.0722 s"
    assert time_label(0.07, 0.0722, 0.43) == "t = 0.07 s (nearest frame to 0.0722 s)"
    assert time_label(0.05, 0.422, 0.05) == "t = 0.05 s (the run ends before 0.422 s)"


def test_render_command_line(run_dir, tmp_path):
    result = gossamer("render", str(run_dir), "--out", str(tmp_path), "--times", "0.03", "--color-by", "velocity",
                      "--animation", "none")
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cone.png", "snapshot_0.03s.png", "unfolding.png"]
    assert coloured_fraction(picture(tmp_path / "snapshot_0.03s.png")) > MIN_COLOURED
