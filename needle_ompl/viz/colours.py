"""What the viewer and the figures colour: plans, their force fields, scales and panels.

- :func:`read_plan` / :func:`plan_view`: a plan file (or object) checked and turned into a
  :class:`PlanView` holding the centreline and the fields n(s) (mN) and f_perp(s) (mN/mm) of
  the final shape; :func:`insertion_frames` gives the same for intermediate shapes
  (follow-the-leader: the shape with the tip at depth d is the prefix s <= d of the path).
- :class:`ColourScale`: one scale shared by all plans, 0 .. the largest value shown, with the
  peaks and the shear threshold as marks; :func:`map_colours` applies a perceptual colormap.
- :func:`colourbar_png` and :func:`legend_png`: readable panels (PNG bytes, drawn with
  Pillow) that the meshcat layer puts in the scene.

Units are the project's (mm, mN, mN/mm); nothing here knows about meshcat or metres.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import force
from .. import params as params_mod
from ..errors import InputError
from ..path import NeedlePath, from_dict, read_json

QUANTITIES: dict[str, tuple[str, str]] = {"f_perp": ("f\u22a5", "mN/mm"), "n": ("n", "mN")}
"""Colourable fields: key -> (symbol, unit)."""
DEFAULT_CMAP = "viridis"
PLAN_COLOURS: tuple[tuple[int, int, int], ...] = (
    (230, 159, 0), (86, 180, 233), (213, 94, 0), (204, 121, 167), (0, 114, 178), (240, 228, 66),
)
"""Identity colours of plans (Okabe-Ito, colour-blind safe), in plan order."""


@dataclass(frozen=True, eq=False)
class PlanView:
    """One plan ready to draw: centreline samples (mm) and the fields of the final shape."""

    label: str
    source: str
    plan: Mapping[str, Any]
    path: NeedlePath
    params: params_mod.ForceParams
    s: np.ndarray
    points: np.ndarray
    n: np.ndarray
    f_perp: np.ndarray
    peak: force.Bottleneck
    shear_depth: float | None
    colour: tuple[int, int, int] = PLAN_COLOURS[0]
    tree: np.ndarray | None = None
    """Search-tree edges (M, 2, 3) in mm, when the plan carries them (:func:`tree_edges`)."""
    caption: str | None = None
    """The legend's heading of the plan (None: its label)."""

    @property
    def length(self) -> float:
        return self.path.total_length

    @property
    def f_shear(self) -> float | None:
        return self.params.f_shear

    def field(self, quantity: str) -> np.ndarray:
        """The sampled field ``quantity`` ("f_perp" or "n") of the final shape."""
        return {"f_perp": self.f_perp, "n": self.n}[quantity]

    def point_at(self, s: float) -> np.ndarray:
        """Centreline point (mm) at arc length ``s``, linearly interpolated."""
        return np.array([np.interp(s, self.s, self.points[:, i]) for i in range(3)])


@dataclass(frozen=True)
class Frame:
    """The shape with the tip at ``depth`` (mm): samples s, points (mm) and its own fields."""

    depth: float
    s: np.ndarray
    points: np.ndarray
    n: np.ndarray
    f_perp: np.ndarray

    def field(self, quantity: str) -> np.ndarray:
        return {"f_perp": self.f_perp, "n": self.n}[quantity]


@dataclass(frozen=True)
class Markers:
    """Insertion site and target pose (mm); ``target_direction`` None: any arrival direction."""

    insertion: np.ndarray
    target: np.ndarray
    target_direction: np.ndarray | None
    insertion_direction: np.ndarray | None = None
    insertion_tolerance: float = 0.5
    tube_radius: float = 1.5

    @classmethod
    def from_scene(cls, scene: Any) -> Markers:
        return cls(scene.insertion, scene.target, scene.target_direction, scene.insertion_direction,
                   scene.insertion_tolerance, scene.needle.tube_radius)

    @classmethod
    def from_plan(cls, plan: dict[str, Any]) -> Markers:
        """From a plan's own ``scene`` and ``needle`` fields (the path's ends as fallback)."""
        sc = plan.get("scene") or {}
        needle = plan.get("needle") or {}
        pts = np.asarray(plan.get("points") or [[0, 0, 0], [0, 0, 1]], float)
        tip_dir = pts[-1] - pts[-2] if len(pts) > 1 else np.array([0.0, 0.0, 1.0])
        radius = float(needle.get("diameter", 1.0)) / 2 + float(needle.get("clearance", 1.0))
        direction = sc.get("target_direction", tip_dir)
        return cls(np.asarray(sc.get("insertion", pts[0]), float),
                   np.asarray(sc.get("target", pts[-1]), float),
                   None if direction is None else np.asarray(direction, float), tube_radius=radius)


def read_plan(path: str | Path) -> dict[str, Any]:
    """Read a plan file; missing, malformed or unsolved plans raise InputError."""
    obj = read_json(path)
    check_plan(obj, str(path))
    return obj


def check_plan(obj: Any, source: str) -> None:
    """A plan must be an object, solved, with segments the path reader accepts."""
    if not isinstance(obj, Mapping):
        raise InputError(source, "", f"expected a plan object, got {type(obj).__name__}")
    if obj.get("solved") is False or obj.get("segments") == []:
        raise InputError(source, "solved", "the plan holds no solution (the planner found none)")


def scene_for_plan(plan: Mapping[str, Any], plan_file: str | Path | None = None) -> Any:
    """The plan's own scene file (``scene.source``), if it exists and still loads; else None.

    A relative source is tried from the working directory, then beside the plan file.
    """
    import sys

    from ..scene import load

    source = (plan.get("scene") or {}).get("source")
    if not isinstance(source, str) or not source:
        return None
    candidates = [Path(source)]
    if plan_file is not None and not Path(source).is_absolute():
        candidates.append(Path(plan_file).parent / source)
    for cand in candidates:
        if cand.is_file():
            try:
                return load(cand)
            except InputError as exc:
                print(f"warning: {exc}; drawing the plans without their scene", file=sys.stderr)
                return None
    return None


def tree_edges(plan: Mapping[str, Any], source: str) -> np.ndarray | None:
    """The plan's optional ``tree``: edges [[x0, y0, z0], [x1, y1, z1]] (or flat 6-lists), mm.

    Returns (M, 2, 3) floats, None when absent or empty; anything else raises InputError.
    """
    raw = plan.get("tree")
    if raw is None or (isinstance(raw, list) and not raw):
        return None
    try:
        edges = np.asarray(raw, float)
    except (TypeError, ValueError):
        edges = np.empty(0)
    if edges.ndim < 2 or edges.size % 6 or not np.all(np.isfinite(edges)):
        raise InputError(source, "tree", "expected a list of edges [[x0, y0, z0], [x1, y1, z1]] (mm)")
    return edges.reshape(-1, 2, 3)


def plan_view(plan: Mapping[str, Any], source: str, label: str | None = None,
              colour: tuple[int, int, int] = PLAN_COLOURS[0], spacing: float = 0.5) -> PlanView:
    """Check ``plan`` and sample its centreline and fields every ``spacing`` mm (joins kept)."""
    check_plan(plan, source)
    raw_model = plan.get("force_model")
    model = (params_mod.PRESETS[params_mod.DEFAULT_PRESET] if raw_model is None
             else params_mod.resolve(raw_model, f"{source}: force_model"))
    path = from_dict(plan, source, kappa_max=model.kappa_max)
    cl = path.sample(spacing)
    prof = force.profile(path.curvature, path.length, model, s=cl.s, tissue=path.tissue)
    peak = force.bottleneck(path.curvature, path.length, model, path.tissue)
    depth = (None if model.f_shear is None
             else force.shear_depth(path.curvature, path.length, model, model.f_shear, path.tissue))
    name = label or str(plan.get("objective") or Path(source).stem)
    return PlanView(name, source, plan, path, model, cl.s, cl.points, prof.n, prof.f_perp, peak,
                    depth, colour, tree_edges(plan, source))


def risk_summary(plan: Mapping[str, Any]) -> str:
    """The plan's risk block (``plan --risk-runs``) in one phrase, or "" without one."""
    block = plan.get("risk")
    if not isinstance(block, Mapping) or block.get("cvar") is None:
        return ""
    damage = block.get("p_damage")
    level = round(100 * float(block.get("alpha", 0.9)))
    return (f"executed x{block.get('runs')}: CVaR{level} {float(block['cvar']):.3g} mN/mm"
            + ("" if damage is None else f", P(damage) {100 * float(damage):.1f} %")
            + f", error q90 {float(block.get('target_error_q90', float('nan'))):.2f} mm")


def plan_views(plans: Sequence[tuple[Mapping[str, Any], str]], spacing: float = 0.5) -> list[PlanView]:
    """Views of several (plan, source) pairs with distinct labels and identity colours."""
    names = [str(p.get("objective") or Path(src).stem) for p, src in plans]
    labels: list[str] = []
    for i, (name, (_, src)) in enumerate(zip(names, plans, strict=True)):
        label = name if names.count(name) == 1 else f"{name} ({Path(src).stem})"
        labels.append(f"{label} #{i + 1}" if label in labels else label)
    out = [plan_view(plan, src, label, PLAN_COLOURS[i % len(PLAN_COLOURS)], spacing)
           for i, ((plan, src), label) in enumerate(zip(plans, labels, strict=True))]
    return out


def insertion_frames(view: PlanView, count: int, spacing: float = 2.0) -> list[Frame]:
    """``count`` shapes with the tip at depths L/count, 2L/count, ..., L (follow-the-leader).

    Each frame's fields come from its own shape (force.prefix), sampled every ``spacing`` mm.
    """
    p = view.path
    out = []
    for k in range(1, count + 1):
        depth = p.total_length * k / count
        kap, lengths = force.prefix(p.curvature, p.length, depth)
        tis = None if p.tissue is None else force.Tissue(
            p.tissue.mu_rot[: kap.size], p.tissue.mu_norot[: kap.size], p.tissue.f_c[: kap.size])
        sub = NeedlePath(kap, p.bend_angle[: kap.size], lengths, p.start_position, p.start_rotation)
        cl = sub.sample(spacing)
        prof = force.profile(kap, lengths, view.params, s=cl.s, tissue=tis)
        out.append(Frame(depth, cl.s, cl.points, prof.n, prof.f_perp))
    return out


# --------------------------------------------------------------------------------------------
# Scales and colours


@dataclass(frozen=True)
class Mark:
    """A labelled value on a colour bar; ``colour`` is RGB 0-255."""

    value: float
    label: str
    colour: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True)
class ColourScale:
    """Maps ``quantity`` values vmin..vmax onto ``cmap``; ``marks`` above vmax sit at the top."""

    quantity: str
    vmin: float
    vmax: float
    cmap: str = DEFAULT_CMAP
    marks: tuple[Mark, ...] = field(default_factory=tuple)

    @property
    def title(self) -> str:
        symbol, unit = QUANTITIES[self.quantity]
        return f"{symbol} ({unit})"


def colour_scale(quantity: str, views: Sequence[PlanView], frames: Sequence[Sequence[Frame]] = (),
                 cmap: str = DEFAULT_CMAP, vmax: float | None = None) -> ColourScale:
    """The scale 0..max of ``quantity`` over the final shapes and every frame of every plan.

    For f_perp the marks are each plan's bottleneck (the peak over the whole insertion) and
    the shear threshold f_shear of the force models; for n, each plan's insertion force n(0).
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"unknown quantity {quantity!r}")
    top = 0.0
    for v in views:
        top = max(top, float(np.max(v.field(quantity), initial=0.0)))
        if quantity == "f_perp":
            top = max(top, v.peak.cost)
    for fs in frames:
        for fr in fs:
            top = max(top, float(np.max(fr.field(quantity), initial=0.0)))
    if vmax is not None:
        top = float(vmax)
    if not (math.isfinite(top) and top > 0):
        top = 1.0
    marks: list[Mark] = []
    for v in views:
        if quantity == "f_perp":
            marks.append(Mark(v.peak.cost, f"peak {v.peak.cost:.3g} ({v.label})", v.colour))
        else:
            marks.append(Mark(float(v.n[0]), f"n(0) {v.n[0]:.4g} ({v.label})", v.colour))
    if quantity == "f_perp":
        for shear in sorted({v.f_shear for v in views if v.f_shear is not None}):
            marks.append(Mark(shear, f"f_shear {shear:.3g}", (200, 0, 0)))
    return ColourScale(quantity, 0.0, top, cmap, tuple(marks))


_LUTS: dict[str, tuple[str, ...]] = {
    "viridis": (
        "44015446075a470d6047136548186a481d6f482374482878472d7b46327e453781443b844240864045883e49893d4e8a"
        "3b528b39568c375b8d355f8d33638d31678e2f6b8e2e6f8e2c728e2a768e297a8e277e8e26828e25858e23898e228d8d"
        "21918c1f948c1f988b1e9c891fa08820a38622a78525ab8228ae802db27d32b67a38b9773fbc7346c06f4ec36b56c667"
        "5ec96267cc5c70cf577ad15184d44b8ed64598d83ea2da37addc30b8de29c2df23cde11dd8e219e2e418ece51bf6e620"
        "fde725"
    ),
    "inferno": (
        "00000402010a04031207051b0b072410092d150b371b0c41210c4a280b532f0a5b3609613d0965440a684a0c6b510e6c"
        "57106e5d126e64156e6a176e71196e771c6d7d1e6d84206b8a226a9025689727669d2964a32c61a92e5eb0315bb63458"
        "bc3754c13a50c73e4ccc4248d24644d74b3fdb503be05536e45a31e8602deb6628ef6c23f1731df47918f68013f8870e"
        "f98e09fb9606fb9d07fca50afcac11fcb418fbbc21fac42af9cb35f7d340f5db4cf3e35af2ea69f1f179f3f68af8fb9a"
        "fcffa4"
    ),
    "magma": (
        "00000402010903031206051a0a08220e0b2b130d34180f3d1d114722115029115a2f116336106b3d0f71440f764a1079"
        "51127c57157e5d177f641a806a1c81701f817621817c2382832681892881902a81962c809c2e7fa3307eaa337db0357b"
        "b73779bd3977c43c75ca3e72d0416fd6456cdc4869e24d66e75263eb5760ef5d5ef2645cf56b5cf7725cf9795dfa815f"
        "fc8961fc9065fd9869fe9f6dfea772feae77feb67cfebd82fec488fecc8ffed395fdda9cfde2a3fde9aafcf0b2fcf7b9"
        "fcfdbf"
    ),
    "plasma": (
        "0d088719068c2206902a059331059738049a3f049c46039f4c02a15302a35901a56001a66600a76c00a87201a87801a8"
        "7e03a88405a78a09a58f0da49511a19a169fa01a9ca51f99aa2395ae2892b32c8eb7318abc3587c03a83c43e7fc8437b"
        "cc4778cf4c74d35171d6556dda5a6add5e66e06363e3685fe66c5ce97158eb7655ee7b51f0804ef3854bf58b47f79044"
        "f89540fa9b3dfba139fca636fdac33fdb22ffeb82cfebe2afdc527fdcb26fcd225fad824f8df25f6e626f4ed27f1f426"
        "f0f921"
    ),
    "cividis": (
        "00224e00255400285b002b62002e6a0030700533711235701a386f213b6e273e6e2d416d32436d36466c3b496c3f4c6c"
        "434e6c47516c4b546c4f576c535a6d565c6d5a5f6e5e626e61656f656870686a716c6d726f7073727374767676797977"
        "7d7c78807f788482798885788c8878908b78938e789791779b94769f9775a39a74a79d73aba072afa471b4a76fb8aa6e"
        "bcae6cc0b16ac4b468c8b866cdbb63d1bf61d5c25edac65bdec958e2cd54e7d150ebd44bf0d846f5dc41f9e03afee434"
        "fee838"
    ),
}
"""65 evenly spaced samples (RRGGBB) of matplotlib's perceptual maps, interpolated linearly
(within 6/255 of matplotlib's): the viewer need not import matplotlib, which costs 0.7 s."""


def colormap(name: str) -> Callable[[np.ndarray], np.ndarray]:
    """t in [0, 1] -> (N, 3) RGB in [0, 1]; embedded for the maps above, else matplotlib's."""
    if name in _LUTS:
        hexes = "".join(_LUTS[name])
        lut = np.frombuffer(bytes.fromhex(hexes), np.uint8).reshape(-1, 3) / 255.0
        knots = np.linspace(0.0, 1.0, len(lut))
        return lambda t: np.stack([np.interp(np.asarray(t, float), knots, lut[:, i]) for i in range(3)], -1)
    from matplotlib import colormaps

    if name not in colormaps:
        raise ValueError(f"unknown colormap {name!r}")
    cmap = colormaps[name]
    return lambda t: np.asarray(cmap(np.asarray(t, float)))[..., :3]


def map_colours(values: np.ndarray, scale: ColourScale) -> np.ndarray:
    """(N,) values -> (N, 3) float32 RGB in [0, 1]; values beyond the scale are clipped."""
    t = (np.asarray(values, float) - scale.vmin) / max(scale.vmax - scale.vmin, 1e-300)
    t = np.clip(np.nan_to_num(t, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return colormap(scale.cmap)(t).astype(np.float32)


def hex_colour(rgb: Sequence[float]) -> int:
    """RGB 0-255 -> 0xRRGGBB."""
    r, g, b = (int(round(c)) for c in rgb)
    return (r << 16) | (g << 8) | b


# --------------------------------------------------------------------------------------------
# Panels (PNG)


def _font(size: int):
    """DejaVu Sans (shipped with matplotlib, found without importing it), else Pillow's."""
    import importlib.util

    from PIL import ImageFont

    spec = importlib.util.find_spec("matplotlib")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        try:
            ttf = Path(folder) / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
            return ImageFont.truetype(str(ttf), size)
        except OSError:
            pass
    try:
        return ImageFont.truetype("DejaVuSans.ttf", size)
    except OSError:
        return ImageFont.load_default(size=size)


def _png(img) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def _ticks(vmax: float) -> np.ndarray:
    raw = vmax / 5.0
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    return np.arange(0.0, vmax * (1 + 1e-9), step)


def colourbar_png(scale: ColourScale, height: int = 720) -> tuple[bytes, float]:
    """A vertical colour bar with ticks, title and marks; returns (PNG bytes, width/height).

    Marks are drawn as coloured lines across the bar with their labels to the right; a mark
    above vmax is drawn as an arrow at the top, labelled "(above scale)".
    """
    from PIL import Image, ImageDraw

    width = int(height * 0.7)
    img = Image.new("RGBA", (width, height), (255, 255, 255, 215))
    draw = ImageDraw.Draw(img)
    big, small = _font(int(height * 0.05)), _font(int(height * 0.034))
    top, bottom, x0, bar_w = int(height * 0.11), int(height * 0.95), int(width * 0.08), int(width * 0.13)
    draw.text((x0, int(height * 0.025)), scale.title, fill=(0, 0, 0), font=big)
    lut = (colormap(scale.cmap)(np.linspace(1, 0, bottom - top)) * 255).astype(np.uint8)
    img.paste(Image.fromarray(np.repeat(lut[:, None, :], bar_w, axis=1), "RGB"), (x0, top))
    draw.rectangle([x0, top, x0 + bar_w, bottom], outline=(0, 0, 0), width=2)

    def y_of(v: float) -> int:
        return int(round(bottom - (v - scale.vmin) / (scale.vmax - scale.vmin) * (bottom - top)))

    for t in _ticks(scale.vmax):
        y = y_of(float(t))
        draw.line([x0 - 8, y, x0, y], fill=(0, 0, 0), width=2)
    tick_x = x0 + bar_w + 8
    label_x = tick_x + int(width * 0.03)
    for t in _ticks(scale.vmax):
        draw.text((x0 + bar_w + 6, y_of(float(t))), f"{t:g}", fill=(60, 60, 60), font=small, anchor="lm")
    used: list[int] = []
    for mark in sorted(scale.marks, key=lambda m: -m.value):
        above = mark.value > scale.vmax * (1 + 1e-9)
        y = top if above else y_of(mark.value)
        colour = tuple(int(c) for c in mark.colour)
        if above:
            draw.polygon([(x0, top - 2), (x0 + bar_w, top - 2), (x0 + bar_w // 2, top - 16)], fill=colour)
        else:
            draw.line([x0 - 4, y, x0 + bar_w + 4, y], fill=colour, width=5)
        ly = y
        while any(abs(ly - u) < int(height * 0.04) for u in used):
            ly += int(height * 0.04)
        used.append(ly)
        text = mark.label + (" \u25b2 above" if above else "")
        draw.line([x0 + bar_w + 4, y, label_x + int(width * 0.12), ly], fill=colour, width=2)
        draw.text((label_x + int(width * 0.13), ly), text, fill=colour if sum(colour) < 500 else (0, 0, 0),
                  font=small, anchor="lm", stroke_width=0)
    return _png(img), width / height


Swatch = tuple[str, tuple[int, int, int]]
"""A legend row: name and colour (RGB 0-255)."""


def legend_png(entries: Sequence[tuple[str, tuple[int, int, int], str]],
               notes: Sequence[str] = (), row: int = 44,
               swatches: Sequence[Swatch] = ()) -> tuple[bytes, float]:
    """A legend of plans (label, identity colour, detail line; two rows each), then swatches
    (name, colour; one row each: the anatomy's structures), then notes; (PNG, aspect)."""
    from PIL import Image, ImageDraw

    width = row * 14
    height = row * (len(entries) * 2 + len(swatches) + len(notes)) + row // 2
    img = Image.new("RGBA", (width, height), (255, 255, 255, 215))
    draw = ImageDraw.Draw(img)
    big, small = _font(int(row * 0.62)), _font(int(row * 0.48))
    y = row // 4
    for label, colour, detail in entries:
        draw.rectangle([row // 4, y + row // 6, row // 4 + row, y + row - row // 6], fill=colour,
                       outline=(0, 0, 0))
        draw.text((row * 3 // 2, y + row // 2), label, fill=(0, 0, 0), font=big, anchor="lm")
        draw.text((row * 3 // 2, y + row + row // 2), detail, fill=(50, 50, 50), font=small, anchor="lm")
        y += 2 * row
    for name, colour in swatches:
        draw.rectangle([row // 4 + row // 4, y + row // 4, row // 4 + 3 * row // 4, y + row - row // 4],
                       fill=tuple(int(c) for c in colour), outline=(0, 0, 0))
        draw.text((row * 3 // 2, y + row // 2), name, fill=(0, 0, 0), font=small, anchor="lm")
        y += row
    for note in notes:
        draw.text((row // 4, y + row // 2), note, fill=(70, 70, 70), font=small, anchor="lm")
        y += row
    return _png(img), width / height
