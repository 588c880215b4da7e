"""Pictures and animations of a run's VTK series, rendered off screen with pyvista.

``gossamer render RUN_DIR`` (and ``gossamer run --render``) writes into the run
directory:

- ``snapshot_<t>s.png``: side views at chosen times; by default the paper's
  unfolding figure: 7.22e-3, 7.22e-2, 0.172, 0.422 s for uniform (or
  Voronoi) charge, 2.02e-3, 2.22e-2, 0.122, 0.422 s for tip charge;
- ``unfolding.png``: those snapshots side by side;
- ``cone.png``: a 3D view of the last frame (the cone of the paper's 2, 4 and 8 thread figure);
- ``animation.gif`` (or ``.mp4``): every frame of the run (at most
  ``max_frames``, evenly chosen).

Threads are tubes whose radius is the thread radius times a stated factor
(300 nm would be invisible next to 0.5 m), coloured by a point array of the
frames; every image carries its time, the array's colour bar, the scale
factors and a scale bar. Views use a parallel projection, so the scale bar
holds everywhere in the picture plane. With several run directories the
command also writes ``cones.png``, their final cones side by side.
"""

from __future__ import annotations

import argparse
import ctypes.util
import math
import os
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gossamer.core.errors import GossamerError
from gossamer.io.vtk import read_collection

# The paper's unfolding figure (Sec. III, "Thread unfolding Dynamics"), s.
PAPER_TIMES = {
    "uniform": (7.22e-3, 7.22e-2, 0.172, 0.422),
    "tip": (2.02e-3, 2.22e-2, 0.122, 0.422),
}
UNITS = {"velocity": "m/s", "charge": "C", "curvature": "1/m", "tension": "N"}
DEFAULT_ARRAY = "tension"
SNAPSHOT_SIZE = (480, 720)    # px, portrait: the threads stand upright
CONE_SIZE = (720, 720)
ANIMATION_SIZE = (400, 600)
TUBE_FRACTION = 0.004         # default drawn tube radius / thread length
SPIDER_OVER_TUBE = 3.0        # the spider is drawn at least this many tube radii wide
# Where the threads go in a picture (fractions of width and height from the lower left): the
# colour bar takes the right, the labels the top, the scale bar the bottom.
MODEL_BOX = (0.03, 0.76, 0.11, 0.86)


class RenderError(GossamerError):
    """A run directory cannot be rendered (no VTK series, unknown array, no encoder)."""


def pyvista_off_screen():
    """pyvista set up for rendering without a display (EGL when there is no X server)."""
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    if not os.environ.get("DISPLAY") and sys.platform.startswith("linux") and ctypes.util.find_library("EGL"):
        # Skips VTK's X11 attempt (and its warning) before it falls back to EGL.
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista

    pyvista.OFF_SCREEN = True
    return pyvista


def nice(value: float, up: bool = False) -> float:
    """The 1, 2, 5 x 10^k number at or below ``value`` (at or above it if ``up``)."""
    exponent = math.floor(math.log10(value))
    mantissa = value / 10.0 ** exponent * (1 + 1e-12 * (-1 if up else 1))
    if up:
        pick = next(s for s in (1.0, 2.0, 5.0, 10.0) if s >= mantissa)
    else:
        pick = next(s for s in (5.0, 2.0, 1.0) if s <= mantissa)
    return pick * 10.0 ** exponent


def length_text(metres: float) -> str:
    """A length with a fitting unit: 5 cm, 200 um, 1 m."""
    for unit, size in (("m", 1.0), ("cm", 1e-2), ("mm", 1e-3), ("um", 1e-6)):
        if metres >= size * (1 - 1e-9):
            return f"{metres / size:g} {unit}"
    return f"{metres:.3g} m"


@dataclass
class Run:
    """A run directory: its resolved case and its frames (time in s, .vtu path)."""

    directory: Path
    case: dict
    frames: list[tuple[float, Path]]

    @property
    def distribution(self) -> str:
        """Where the thread charge sits: tip, uniform, voronoi (uniform without [charge])."""
        return self.case.get("charge", {}).get("distribution", "uniform")

    @property
    def times(self) -> np.ndarray:
        return np.array([t for t, _ in self.frames])

    def describe(self) -> str:
        n = self.case["threads"]["count"]
        charge = f"{self.distribution} charge" if "charge" in self.case else "no charge"
        return f"{n} thread{'s' if n != 1 else ''}, {charge}"


def load_run(run_dir) -> Run:
    """Read ``case.toml`` and ``threads.pvd`` of a run directory."""
    directory = Path(run_dir)
    pvd, case_file = directory / "threads.pvd", directory / "case.toml"
    if not pvd.is_file() or not case_file.is_file():
        raise RenderError(f"{directory}: no VTK series (threads.pvd) or case.toml to render. "
                          f"Fix: give a run directory written with [output] vtk = true")
    frames = [(t, p) for t, p in read_collection(pvd) if p.is_file()]
    if not frames:
        raise RenderError(f"{pvd}: the collection lists no frame that exists. Fix: rerun the case")
    return Run(directory, tomllib.loads(case_file.read_text()), frames)


@dataclass
class Frame:
    """One frame ready to draw: the threads as lines with point data, the spider's position."""

    time: float
    lines: object          # pyvista.PolyData
    spider: np.ndarray     # (3,) m


def read_lines(path: Path, time: float) -> Frame:
    """Read a .vtu frame as poly-lines (one per thread) carrying its point data."""
    pv = pyvista_off_screen()
    grid = pv.read(path)
    cells = grid.cells_dict[pv.CellType.POLY_LINE]
    lines = np.hstack([np.full((len(cells), 1), cells.shape[1]), cells]).ravel()
    poly = pv.PolyData(np.asarray(grid.points, dtype=float), lines=lines)
    for name in grid.point_data.keys():
        poly.point_data[name] = grid.point_data[name]
    return Frame(time, poly, np.asarray(grid.points[0], dtype=float))


def scalar_values(frame: Frame, array: str) -> np.ndarray:
    """The values an array is coloured by: itself, or its magnitude for vectors."""
    values = np.asarray(frame.lines.point_data[array])
    return np.linalg.norm(values, axis=1) if values.ndim == 2 else values


def array_title(array: str) -> str:
    unit = "N" if array.startswith("force_") else UNITS.get(array, "")
    magnitude = "|" + array + "|" if array in ("velocity",) or array.startswith("force_") else array
    return f"{magnitude} ({unit})" if unit else magnitude


@dataclass
class Style:
    """What every picture of a run shares: array, colour range, drawn radii and their factors."""

    array: str
    clim: tuple[float, float]
    tube_radius: float     # m, as drawn
    tube_scale: float
    spider_radius: float   # m, as drawn
    spider_scale: float
    cmap: str = "viridis"

    def note(self) -> str:
        spider = "" if self.spider_scale == 1 else f", spider radius x {self.spider_scale:g}"
        return f"tube radius x {self.tube_scale:g}{spider}"


def make_style(run: Run, frames: list[Frame], array: str, tube_scale: float | None) -> Style:
    """Colour range over ``frames`` (0.5 and 99.5 percentiles: one violent first step does not wash
    out the rest) and tube/spider scale factors (nice numbers, stated on the images)."""
    available = frames[0].lines.point_data.keys()
    if array not in available:
        raise RenderError(f"{run.directory}: no point array '{array}' to colour by. "
                          f"Fix: choose one of {', '.join(sorted(available))}")
    values = np.concatenate([scalar_values(f, array) for f in frames])
    lo, hi = (float(v) for v in np.percentile(values, [0.5, 99.5]))
    if not hi > lo:
        pad = abs(hi) * 0.5 or 1.0
        lo, hi = lo - pad, hi + pad
    th = run.case["threads"]
    r_t, r_s = th["radius"], run.case["spider"]["radius"]
    scale = tube_scale or nice(TUBE_FRACTION * th["length"] / r_t)
    tube = r_t * scale
    spider_scale = 1.0 if r_s >= SPIDER_OVER_TUBE * tube else nice(SPIDER_OVER_TUBE * tube / r_s, up=True)
    return Style(array, (lo, hi), tube, scale, r_s * spider_scale, spider_scale)


@dataclass
class View:
    """A parallel-projection camera: the direction it looks along, screen up, world units per half height."""

    direction: np.ndarray  # unit vector from the camera towards the scene
    up: np.ndarray
    half_height: float     # m
    aspect: float          # width / height

    @property
    def right(self) -> np.ndarray:
        return np.cross(self.direction, self.up)

    def focal_point(self, frame: Frame) -> np.ndarray:
        """The picture's centre, chosen so that the frame's threads sit in the middle of MODEL_BOX
        (the camera follows the spider)."""
        x = np.asarray(frame.lines.points)
        basis = np.stack([self.right, self.up])
        screen = x @ basis.T
        middle = 0.5 * (screen.min(axis=0) + screen.max(axis=0))
        x0, x1, y0, y1 = MODEL_BOX
        half = np.array([self.half_height * self.aspect, self.half_height])
        middle -= 2.0 * half * (np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)]) - 0.5)
        return middle @ basis + float(np.mean(x @ self.direction)) * self.direction


def side_direction(frame: Frame, up: np.ndarray) -> np.ndarray:
    """Horizontal view direction along which the threads spread least (the plane of two threads)."""
    x = np.asarray(frame.lines.points) - frame.spider
    horizontal = x - np.outer(x @ up, up)
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(up, helper)
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    coords = np.stack([horizontal @ a, horizontal @ b], axis=1)
    w, vecs = np.linalg.eigh(coords.T @ coords)
    least = vecs[:, 0] if w[1] > w[0] * (1 + 1e-9) else np.array([1.0, 0.0])
    d = least[0] * a + least[1] * b
    return -d / np.linalg.norm(d)  # look towards -d from the +d side


def fit_view(frames: list[Frame], direction, up, size, margin=1.08, pad=0.0) -> View:
    """A view that shows every frame inside MODEL_BOX, each centred on its own threads, at one scale."""
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    up = np.asarray(up, float) - np.dot(up, direction) * direction
    up /= np.linalg.norm(up)
    aspect = size[0] / size[1]
    right = np.cross(direction, up)
    x0, x1, y0, y1 = MODEL_BOX
    half = 0.0
    for frame in frames:
        x = np.asarray(frame.lines.points)
        width = np.ptp(x @ right) + 2 * pad
        height = np.ptp(x @ up) + 2 * pad
        half = max(half, 0.5 * height / (y1 - y0), 0.5 * width / (aspect * (x1 - x0)))
    return View(direction, up, margin * max(half, 1e-9), aspect)


def tip_ring(frame: Frame, n_threads: int):
    """A closed line through the thread tips, ordered by angle about the spider (the cone's rim)."""
    pv = pyvista_off_screen()
    x = np.asarray(frame.lines.points)
    tips = x[np.arange(1, n_threads + 1) * (len(x) - 1) // n_threads]
    offset = tips - tips.mean(axis=0)
    order = np.argsort(np.arctan2(offset[:, 1], offset[:, 0]))
    ring = tips[np.append(order, order[0])]
    return pv.lines_from_points(ring)


def draw(plotter, frame: Frame, style: Style, view: View, label: str, rim: int = 0) -> None:
    """Put one frame on ``plotter``: tubes, spider, camera, labels, colour bar and scale bar;
    with ``rim`` threads (3 or more), a faint line through their tips."""
    pv = pyvista_off_screen()
    if rim >= 3:
        plotter.add_mesh(tip_ring(frame, rim), color="silver", line_width=1, name="rim")
    tubes = frame.lines.tube(radius=style.tube_radius, n_sides=16, capping=True)
    tubes.point_data["colour"] = scalar_values(Frame(frame.time, tubes, frame.spider), style.array)
    plotter.add_mesh(tubes, scalars="colour", clim=style.clim, cmap=style.cmap, name="threads",
                     smooth_shading=True, scalar_bar_args=dict(
                         title=array_title(style.array), vertical=True, position_x=0.80, position_y=0.15,
                         width=0.07, height=0.55, fmt="%.2e", color="black", title_font_size=16,
                         label_font_size=14, n_labels=5))
    plotter.add_mesh(pv.Sphere(radius=style.spider_radius, center=frame.spider), color="dimgray",
                     smooth_shading=True, name="spider")
    centre = view.focal_point(frame)
    camera = plotter.camera
    camera.parallel_projection = True
    camera.focal_point = centre
    camera.position = centre - view.direction * 10.0 * view.half_height
    camera.up = view.up
    camera.parallel_scale = view.half_height
    # Scale bar: about a quarter of the picture width, lower left, in the picture plane.
    half_width = view.half_height * view.aspect
    bar = nice(0.45 * half_width)
    start = centre - 0.90 * half_width * view.right - 0.90 * view.half_height * view.up
    plotter.add_mesh(pv.Line(start, start + bar * view.right), color="black", line_width=4, name="bar")
    plotter.add_point_labels([start + 0.5 * bar * view.right + 0.05 * view.half_height * view.up],
                             [length_text(bar)], font_size=18, text_color="black", shape=None,
                             show_points=False, always_visible=True, name="bar_label", justification_horizontal="center")
    width, height = plotter.window_size
    for text, at, name, top, right in ((label, (8, height - 6), "label", True, False),
                                       (style.note(), (width - 8, 6), "note", False, True)):
        actor = plotter.add_text(text, position=at, font_size=9, color="black", name=name)
        prop = actor.GetTextProperty()  # fixed size, anchored at its corner
        prop.SetVerticalJustification(2 if top else 0)
        prop.SetJustification(2 if right else 0)
    plotter.reset_camera_clipping_range()


def new_plotter(size):
    pv = pyvista_off_screen()
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white")
    plotter.enable_anti_aliasing("msaa")
    return plotter


def time_label(t: float, asked: float | None, t_last: float) -> str:
    """"t = 0.0722 s", with a note when the frame shown is not at the time asked for (3 digits)."""
    text = f"t = {t:.3g} s"
    if asked is None or f"{asked:.3g}" == f"{t:.3g}":
        return text
    if asked > t_last:
        return f"{text} (the run ends before {asked:.3g} s)"
    return f"{text} (nearest frame to {asked:.3g} s)"


def nearest_frames(run: Run, times) -> list[int]:
    """Index of the frame nearest each time asked for."""
    t = run.times
    return [int(np.argmin(np.abs(t - asked))) for asked in times]


def screenshot(plotter) -> np.ndarray:
    plotter.render()
    return np.asarray(plotter.screenshot(return_img=True))[..., :3]


def save_png(image: np.ndarray, path: Path) -> Path:
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(image)).save(path)
    return path


def side_by_side(images: list[np.ndarray]) -> np.ndarray:
    """Images of one height in a row, separated by a thin white gap."""
    height = max(im.shape[0] for im in images)
    gap = np.full((height, 8, 3), 255, dtype=np.uint8)
    padded = [np.pad(im, ((0, height - im.shape[0]), (0, 0), (0, 0)), constant_values=255) for im in images]
    return np.concatenate([part for im in padded for part in (im, gap)][:-1], axis=1)


def side_view(run: Run, picks, array, tube_scale, size):
    """Frames ``picks`` of a run, their common style, a side view framing them all, and a plotter."""
    frames = [read_lines(run.frames[i][1], run.frames[i][0]) for i in picks]
    style = make_style(run, frames, array, tube_scale)
    up = np.array([0.0, 0.0, 1.0])
    view = fit_view(frames, side_direction(frames[-1], up), up, size, pad=style.spider_radius)
    return frames, style, view, new_plotter(size)


def render_snapshots(run: Run, out: Path, times, array, tube_scale, size=SNAPSHOT_SIZE):
    """One side view per time asked for and their strip ``unfolding.png``; returns the paths."""
    picks = nearest_frames(run, times)
    frames, style, view, plotter = side_view(run, picks, array, tube_scale, size)
    written, images = [], []
    t_last = run.times[-1]
    for asked, frame in zip(times, frames):
        draw(plotter, frame, style, view, f"{time_label(frame.time, asked, t_last)}\n{run.describe()}")
        images.append(screenshot(plotter))
        written.append(save_png(images[-1], out / f"snapshot_{asked:.3g}s.png"))
    plotter.close()
    written.append(save_png(side_by_side(images), out / "unfolding.png"))
    return written


def cone_view(frame: Frame, size, pad=0.0) -> View:
    """3D view of the cone: from the side, 25 degrees above the spider's horizontal plane."""
    up = np.array([0.0, 0.0, 1.0])
    side = side_direction(frame, up)
    turn = np.cross(up, side)  # rotate 30 degrees about z, so that no two threads hide each other
    side = np.cos(np.radians(30)) * side + np.sin(np.radians(30)) * turn
    elevation = np.radians(25)
    direction = np.cos(elevation) * side - np.sin(elevation) * up
    return fit_view([frame], direction, up, size, pad=pad)


def render_cone(run: Run, out: Path, array, tube_scale, size=CONE_SIZE) -> Path:
    """3D view of the last frame: the cone the threads spread into."""
    t, path = run.frames[-1]
    frame = read_lines(path, t)
    style = make_style(run, [frame], array, tube_scale)
    view = cone_view(frame, size, style.spider_radius)
    plotter = new_plotter(size)
    draw(plotter, frame, style, view, f"t = {t:.3g} s (last frame), 3D view\n{run.describe()}",
         rim=run.case["threads"]["count"])
    image = screenshot(plotter)
    plotter.close()
    return save_png(image, out / "cone.png")


def animation_frames(run: Run, max_frames: int) -> list[int]:
    """Indices of the frames to animate: all of them, or ``max_frames`` evenly spread, first and last kept."""
    n = len(run.frames)
    if n <= max_frames:
        return list(range(n))
    return sorted(set(np.round(np.linspace(0, n - 1, max_frames)).astype(int).tolist()))


def find_ffmpeg() -> str | None:
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:  # noqa: BLE001 - any failure means: no encoder
        return None


def require_ffmpeg() -> str:
    ffmpeg = find_ffmpeg()
    if ffmpeg is None:
        raise RenderError("an MP4 animation needs ffmpeg, which is not installed. "
                          "Fix: pip install imageio-ffmpeg (a dependency of gossamer), or use --animation gif")
    return ffmpeg


def encode_mp4(images: list[np.ndarray], path: Path, fps: float) -> None:
    ffmpeg = require_ffmpeg()
    h, w = images[0].shape[:2]
    command = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
               "-vcodec", "libx264", str(path)]
    subprocess.run(command, input=b"".join(np.ascontiguousarray(im).tobytes() for im in images), check=True)


def encode_gif(images: list[np.ndarray], path: Path, fps: float) -> None:
    from PIL import Image

    pictures = [Image.fromarray(np.ascontiguousarray(im)).convert("P", palette=Image.Palette.ADAPTIVE)
                for im in images]
    pictures[0].save(path, save_all=True, append_images=pictures[1:], duration=round(1000.0 / fps),
                     loop=0, disposal=1)


def render_animation(run: Run, out: Path, array, tube_scale, kind="gif", fps=10.0, max_frames=200,
                     size=ANIMATION_SIZE) -> Path:
    """The whole run as a GIF or MP4: one picture per VTK frame (at most ``max_frames``)."""
    if kind not in ("gif", "mp4"):
        raise RenderError(f"unknown animation format '{kind}'. Fix: use gif or mp4")
    if kind == "mp4":
        require_ffmpeg()
    picks = animation_frames(run, max_frames)
    frames, style, view, plotter = side_view(run, picks, array, tube_scale, size)
    images = []
    for k, frame in enumerate(frames):
        draw(plotter, frame, style, view, f"t = {frame.time:.4g} s  (frame {k + 1}/{len(frames)})\n"
                                          f"{run.describe()}")
        images.append(screenshot(plotter))
    plotter.close()
    path = out / f"animation.{kind}"
    (encode_mp4 if kind == "mp4" else encode_gif)(images, path, fps)
    return path


def render_run(run_dir, out_dir=None, times=None, array=DEFAULT_ARRAY, tube_scale=None, animation="gif",
               fps=10.0, max_frames=200, snapshots=True, cone=True, echo=True) -> list[Path]:
    """Render a run directory (see the module docstring); returns the files written.

    times: snapshot times (s), default the paper's for the run's charge
    distribution; array: point array to colour by (vectors by magnitude);
    tube_scale: drawn tube radius / thread radius (default a nice number giving
    tubes 0.4 % of the thread length thick); animation: "gif", "mp4" or None.
    """
    run = load_run(run_dir)
    if animation == "mp4":
        require_ffmpeg()  # before any picture is made
    out = Path(out_dir) if out_dir is not None else run.directory
    out.mkdir(parents=True, exist_ok=True)
    if times is None:
        times = PAPER_TIMES["tip" if run.distribution == "tip" else "uniform"]
    written = []
    if snapshots and times:
        written += render_snapshots(run, out, list(times), array, tube_scale)
    if cone:
        written.append(render_cone(run, out, array, tube_scale))
    if animation and animation != "none":
        written.append(render_animation(run, out, array, tube_scale, animation, fps, max_frames))
    if echo:
        print(f"rendered {run.directory}: " + ", ".join(str(p) for p in written))
    return written


def render_cones(run_dirs, out_path, array=DEFAULT_ARRAY, tube_scale=None) -> Path:
    """The final cones of several runs (say 2, 4 and 8 threads) side by side in one picture."""
    from PIL import Image

    out_path = Path(out_path)
    images = [np.asarray(Image.open(Path(d) / "cone.png").convert("RGB")) if (Path(d) / "cone.png").is_file()
              else np.asarray(Image.open(render_cone(load_run(d), Path(d), array, tube_scale)).convert("RGB"))
              for d in run_dirs]
    return save_png(side_by_side(images), out_path)


def cmd_render(args) -> int:
    runs = [Path(d) for d in args.run_dir]
    animation = None if args.animation == "none" else args.animation
    for run_dir in runs:
        out = args.out
        if out is not None and len(runs) > 1:
            out = Path(out) / run_dir.name
        render_run(run_dir, out, times=args.times, array=args.color_by, tube_scale=args.tube_scale,
                   animation=animation, fps=args.fps, max_frames=args.max_frames,
                   snapshots=not args.no_snapshots, cone=not args.no_cone or len(runs) > 1)
    if len(runs) > 1:
        target = Path(args.out) if args.out else runs[0]
        dirs = [target / r.name for r in runs] if args.out else runs
        path = render_cones(dirs, target / "cones.png", args.color_by, args.tube_scale)
        print(f"rendered the cones of {len(runs)} runs side by side: {path}")
    return 0


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text} is not > 0")
    return value


def add_command(sub) -> None:
    """The ``render`` sub-command."""
    p = sub.add_parser("render", help="render snapshots, the cone and an animation of run directories",
                       description="Off-screen pictures of a run's VTK series: snapshots at chosen times "
                                   "(default: the paper's unfolding figure), their strip unfolding.png, "
                                   "the final cone cone.png and an animation; with several runs also "
                                   "cones.png, their cones side by side.")
    p.add_argument("run_dir", nargs="+", help="run directory (holds case.toml and threads.pvd)")
    p.add_argument("--out", help="directory for the pictures (default: each run directory; with several "
                                 "runs, one sub-directory per run)")
    p.add_argument("--times", type=float, nargs="+", metavar="T",
                   help="snapshot times in s (default: the paper's, for the run's charge distribution)")
    p.add_argument("--color-by", default=DEFAULT_ARRAY, metavar="ARRAY",
                   help=f"point array to colour by, vectors by magnitude (default {DEFAULT_ARRAY}; also "
                        "charge, curvature, velocity, force_<term>)")
    p.add_argument("--tube-scale", type=positive_float, metavar="X",
                   help="drawn tube radius / thread radius (default: a round number for tubes 0.4%% of "
                        "the thread length thick)")
    p.add_argument("--animation", choices=["gif", "mp4", "none"], default="gif",
                   help="animation format (mp4 needs ffmpeg; default gif)")
    p.add_argument("--fps", type=positive_float, default=10.0, help="animation frames per second")
    p.add_argument("--max-frames", type=int, default=200, help="most frames in the animation (default 200)")
    p.add_argument("--no-snapshots", action="store_true", help="skip the snapshots and their strip")
    p.add_argument("--no-cone", action="store_true", help="skip the 3D view of the last frame "
                                                         "(not with several runs: cones.png needs it)")
    p.set_defaults(func=cmd_render)
