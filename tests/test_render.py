"""Renderer and writer round trip: what is rendered is what the written annotation projects to."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io
import trimesh

from shapepose.data import pascal3d
from shapepose.geometry.camera import project_3d
from shapepose.geometry.rotations import euler_to_matrix
from shapepose.synth.cad import build_model
from shapepose.synth.render import Renderer, RenderItem, overlay
from shapepose.synth.writer import ObjectAnnotation, Viewpoint, write_annotation

W, H = 320, 240


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(W, H)


def _rasterise(uv: np.ndarray, faces: np.ndarray, factor: int = 8) -> np.ndarray:
    """Union of the projected triangles with cv2.fillPoly, supersampled ``factor`` times and kept
    where at least half of a pixel is covered (cv2 alone also fills every pixel an edge touches).

    0-based pixel u spans [u - 0.5, u + 0.5]; on the fine grid that is pixels factor*u .. +factor-1.
    """
    mask = np.zeros((H * factor, W * factor), np.uint8)
    shift = 8
    fine = (uv + 0.5) * factor - 0.5
    for f in faces:
        cv2.fillPoly(mask, [np.rint(fine[f] * (1 << shift)).astype(np.int32)], 1, lineType=cv2.LINE_8,
                     shift=shift)
    coverage = mask.reshape(H, factor, W, factor).mean(axis=(1, 3))
    return coverage >= 0.5


@pytest.mark.parametrize("category,index,view", [
    ("car", 0, (30.0, 12.0, 4.0)), ("chair", 2, (200.0, 25.0, -6.0)), ("aeroplane", 1, (310.0, -20.0, 10.0)),
    ("tvmonitor", 1, (0.0, 5.0, 0.0)),
])
def test_round_trip_render_write_read(renderer: Renderer, tmp_path: Path, category: str, index: int,
                                      view: tuple[float, float, float]) -> None:
    model = build_model(category, index)
    az, el, th = view
    distance, px, py = 14.0, 151.3, 118.6
    item = RenderItem(model.vertices, model.faces, euler_to_matrix(az, el, th), distance, px, py)
    result = renderer.render([item])
    mask = result.instance == 1
    ys, xs = np.nonzero(mask)
    box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    ann = ObjectAnnotation(category, box, truncated=False, occluded=True, difficult=False,
                           viewpoint=Viewpoint(az, el, th, distance, px, py), cad_index=index)
    path = tmp_path / "Annotations" / f"{category}_pascal" / "2008_000001.mat"
    write_annotation(path, "2008_000001.jpg", f"{category}_pascal", W, H, [ann])

    record = scipy.io.loadmat(path)["record"]
    objects = record["objects"][0][0]
    assert objects.shape == (1, 1)
    obj = objects[0, 0]
    vp = obj["viewpoint"]
    read = {k: float(vp[k][0][0][0][0]) for k in ("azimuth", "elevation", "theta", "distance", "focal",
                                                   "viewport", "px", "py")}
    assert read["px"] == pytest.approx(px + 1) and read["py"] == pytest.approx(py + 1)
    uv = project_3d(model.vertices, read["azimuth"], read["elevation"], read["theta"], read["distance"],
                    read["focal"], read["viewport"], read["px"] - 1, read["py"] - 1)
    projected = _rasterise(uv, model.faces)
    iou = (projected & mask).sum() / (projected | mask).sum()
    assert iou >= 0.98, iou
    x1, y1, x2, y2 = obj["bbox"][0]
    assert (int(x1) - 1, int(y1) - 1, int(x2), int(y2)) == box
    assert str(obj["class"][0]) == category
    assert int(obj["cad_index"][0][0]) == index + 1
    assert [int(obj[f][0][0]) for f in ("truncated", "occluded", "difficult")] == [0, 1, 0]
    assert list(record["imgsize"][0][0][0]) == [W, H, 3]


def test_round_trip_through_official_reader(renderer: Renderer, tmp_path: Path) -> None:
    """The project's reader converts the file back to the 0-based values that were rendered."""
    from shapepose.synth.cad import build_database
    from shapepose.synth.writer import write_cad, write_image_sets

    model = build_model("bottle", 0)
    vp = Viewpoint(10.0, 8.0, -3.0, 11.0, 160.2, 121.7)
    item = RenderItem(model.vertices, model.faces, euler_to_matrix(vp.azimuth, vp.elevation, vp.theta),
                      vp.distance, vp.px, vp.py)
    result = renderer.render([item], background=np.full((H, W, 3), 90, np.uint8))
    ys, xs = np.nonzero(result.instance == 1)
    box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    folder = "bottle_pascal"
    (tmp_path / "Images" / folder).mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "Images" / folder / "2008_000007.jpg"), result.color)
    write_annotation(tmp_path / "Annotations" / folder / "2008_000007.mat", "2008_000007.jpg", folder, W, H,
                     [ObjectAnnotation("bottle", box, viewpoint=vp, cad_index=0),
                      ObjectAnnotation("person", (5, 5, 40, 90))])
    write_cad(tmp_path, "bottle", build_database(["bottle"])["bottle"])
    write_image_sets(tmp_path, ["bottle"], {}, {"val": [("2008_000007", {"bottle"}, set())]})
    table = pascal3d.load_instances(tmp_path, ["bottle"])
    assert len(table) == 1
    row = table.iloc[0]
    assert (row.x1, row.y1, row.x2, row.y2) == box
    assert row.split == "test" and row.cad_index == 0
    assert (row.px, row.py, row.distance) == pytest.approx((vp.px, vp.py, vp.distance))
    assert not (row.truncated or row.occluded or row.difficult)


def test_depth_and_instances(renderer: Renderer) -> None:
    box = trimesh.creation.box((0.4, 0.2, 0.3))
    front = RenderItem(box.vertices, box.faces, euler_to_matrix(0, 0, 0), 10.0, 160.0, 120.0,
                       colors=np.array([1.0, 0.0, 0.0]))
    behind = RenderItem(box.vertices, box.faces, euler_to_matrix(0, 0, 0), 12.0, 180.0, 120.0,
                        colors=np.array([0.0, 0.0, 1.0]))
    result = renderer.render([behind, front])
    # azimuth 0, elevation 0: the face at y = -0.1 faces the camera, at camera depth d - 0.1
    assert result.instance[120, 160] == 2
    assert result.depth[120, 160] == pytest.approx(9.9, abs=1e-3)
    assert result.instance[120, 226] == 1 and result.depth[120, 226] == pytest.approx(11.9, abs=1e-3)
    assert result.instance[5, 5] == 0 and np.isinf(result.depth[5, 5])
    assert result.color[120, 160, 0] > 100 and result.color[120, 160, 2] == 0
    assert result.color.dtype == np.uint8 and result.instance.dtype == np.int16
    # the projected origin is the pixel (px, py): the box is centred there
    ys, xs = np.nonzero(renderer.render([front]).instance == 1)
    assert (xs.min() + xs.max()) / 2 == pytest.approx(160.0, abs=0.5)
    assert (ys.min() + ys.max()) / 2 == pytest.approx(120.0, abs=0.5)


def test_overlay_blends_on_silhouette_only() -> None:
    model = build_model("car", 1)
    item = RenderItem(model.vertices, model.faces, euler_to_matrix(45, 10, 0), 20.0, 80.0, 60.0)
    image = np.full((120, 160, 3), 30, np.uint8)
    out = overlay(image, item)
    assert out.shape == image.shape and out.dtype == np.uint8
    changed = np.any(out != image, axis=2)
    assert changed.sum() > 200
    assert not changed[:5].any() and not changed[:, :5].any()
    assert np.array_equal(image, np.full((120, 160, 3), 30, np.uint8))


def _cylinder_item(smooth: bool, sections: int = 48) -> RenderItem:
    mesh = trimesh.creation.cylinder(radius=0.3, height=0.6, sections=sections)
    return RenderItem(np.asarray(mesh.vertices), np.asarray(mesh.faces), euler_to_matrix(30.0, 10.0, 0.0),
                      4.0, W / 2, H / 2, colors=(0.8, 0.5, 0.3), smooth=smooth)


def test_smooth_shading_keeps_silhouettes_and_sharp_edges(renderer: Renderer) -> None:
    flat, smooth = (renderer.render([_cylinder_item(s)]) for s in (False, True))
    assert np.array_equal(flat.instance, smooth.instance)
    box = trimesh.creation.box((0.5, 0.3, 0.4))
    items = [RenderItem(np.asarray(box.vertices), np.asarray(box.faces), euler_to_matrix(40.0, 20.0, 5.0),
                        4.0, W / 2, H / 2, colors=(0.2, 0.6, 0.9), smooth=s) for s in (False, True)]
    flat_box, smooth_box = (renderer.render([it]) for it in items)
    assert np.array_equal(flat_box.color, smooth_box.color)   # every box edge is a crease


def test_smooth_shading_removes_facet_steps(renderer: Renderer) -> None:
    steps = []
    for smooth in (False, True):
        result = renderer.render([_cylinder_item(smooth, sections=12)])
        grey = result.color.astype(np.float64).mean(axis=2)
        inside = (result.instance[:, 1:] == 1) & (result.instance[:, :-1] == 1)
        steps.append(np.abs(np.diff(grey, axis=1))[inside].max())
    assert steps[1] < 0.5 * steps[0]
