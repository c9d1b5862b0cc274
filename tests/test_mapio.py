"""Map loading: ROS map_server, bare images, Stage worlds, vector maps, options, bad input.

Unit cases use small synthetic maps written to ``tmp_path``; the last block loads every real
map in ``../shared/maps`` (``$SODA_SHARED_MAPS`` overrides; skipped if the folder is absent).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image
from realmaps import REAL_MAPS, shared_maps_dir
from scipy import ndimage

from soda.sim.grid import FREE, OCCUPIED, UNKNOWN, MapError, OccupancyGrid
from soda.sim.mapio import (
    apply_load_options,
    builtin_map_names,
    load_map,
    load_ros,
    maps_dir,
    read_image,
    save_ros,
)

# -- helpers ------------------------------------------------------------------------------


def write_image(path: Path, pixels: np.ndarray) -> Path:
    """Save uint8 pixels (row 0 at the top, as in files)."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(path)
    return path


def write_ros(tmp_path: Path, pixels: np.ndarray, **doc) -> Path:
    write_image(tmp_path / "m.pgm", pixels)
    body = {"image": "m.pgm", "resolution": 0.1, "origin": [0.0, 0.0, 0.0], **doc}
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(body))
    return path


def sample_grid() -> OccupancyGrid:
    rng = np.random.default_rng(3)
    cells = rng.choice([FREE, OCCUPIED, UNKNOWN], size=(17, 23), p=[0.6, 0.3, 0.1])
    cells[5, 5] = FREE
    meta = {
        "name": "sample",
        "description": "a map with ünïcode",
        "targets": {"left": [1.5, 2.25], "right": [-3.0, 0.125]},
        "starts": {"a": [0.1, 0.2, 90.0]},
        "corridor_widths_m": [1.5, 2.0],
        "motor": {"drive_mps": 0.25, "turn_dps": 20.0},
    }
    return OccupancyGrid(cells.astype(np.uint8), 0.037, (-3.25, 12.5), meta)


# -- ROS map_server -----------------------------------------------------------------------


@pytest.mark.parametrize("image_format", ["pgm", "png"])
def test_ros_round_trip_is_exact(tmp_path, image_format):
    grid = sample_grid()
    path = save_ros(grid, tmp_path / "sub" / "sample.yaml", image_format=image_format)
    assert (tmp_path / "sub" / f"sample.{image_format}").is_file()
    back = load_ros(path)
    np.testing.assert_array_equal(back.cells, grid.cells)
    assert back.resolution == grid.resolution
    assert back.origin == grid.origin
    assert back.meta == grid.meta


def test_ros_round_trip_of_empty_meta_adds_nothing(tmp_path):
    grid = OccupancyGrid(np.zeros((3, 4), np.uint8), 0.5)
    assert load_ros(save_ros(grid, tmp_path / "e.yaml")).meta == {}


def test_save_ros_converts_tuples_and_numpy_to_plain_yaml(tmp_path):
    grid = OccupancyGrid(np.zeros((3, 4), np.uint8), 0.5, meta={"t": (1, 2), "x": np.float64(2)})
    assert load_ros(save_ros(grid, tmp_path / "p.yaml")).meta == {"t": [1, 2], "x": 2.0}


def test_save_ros_refuses_meta_that_is_not_yaml_data(tmp_path):
    grid = OccupancyGrid(np.zeros((3, 4), np.uint8), 0.5, meta={"bad": object()})
    with pytest.raises(MapError, match="YAML"):
        save_ros(grid, tmp_path / "b.yaml")


def test_foreign_ros_yaml_gets_its_stem_as_name(tmp_path):
    path = write_ros(tmp_path, np.full((4, 4), 254))
    assert load_ros(path).meta == {"name": "m"}


def test_ros_thresholds_and_unknown(tmp_path):
    pixels = np.array([[0, 100, 205, 254, 255]] * 2)
    cells = load_ros(write_ros(tmp_path, pixels)).cells
    # p = (255 - v) / 255: 1.0 occupied; 0.61 and 0.196 between the thresholds; ~0 free.
    assert cells[0].tolist() == [OCCUPIED, UNKNOWN, UNKNOWN, FREE, FREE]
    cells = load_ros(write_ros(tmp_path, pixels, occupied_thresh=0.5, free_thresh=0.3)).cells
    assert cells[0].tolist() == [OCCUPIED, OCCUPIED, FREE, FREE, FREE]


def test_ros_negate_swaps_black_and_white(tmp_path):
    pixels = np.array([[0, 255, 0], [255, 0, 255]])
    cells = load_ros(write_ros(tmp_path, pixels, negate=1)).cells
    assert cells[::-1].tolist() == [[FREE, OCCUPIED, FREE], [OCCUPIED, FREE, OCCUPIED]]


def test_ros_origin_and_row_flip(tmp_path):
    pixels = np.full((10, 20), 254)
    pixels[0, 19] = 0  # top-right pixel of the image file
    grid = load_ros(write_ros(tmp_path, pixels, resolution=0.5, origin=[-3.0, 2.0, 0.0]))
    assert grid.origin == (-3.0, 2.0)
    assert grid.extent == (-3.0, 7.0, 2.0, 7.0)
    row, col = grid.world_to_cell(6.9, 6.9)  # the top-right corner in the world
    assert (row, col) == (9, 19) and grid.cells[row, col] == OCCUPIED
    assert grid.cells[grid.world_to_cell(-2.9, 2.1)] == FREE


def test_ros_relative_image_path_and_load_map_meta(tmp_path):
    path = write_ros(tmp_path, np.full((4, 4), 254))
    grid = load_map(path)
    assert grid.meta["name"] == "m" and grid.meta["source"] == str(path)
    assert load_map(path, name="mine").name == "mine"
    assert grid.meta["load_options"] == {
        "resolution": None,
        "unknown_as_wall": False,
        "close_gaps_m": 0.0,
        "thicken_m": 0.0,
    }


# -- bare images ----------------------------------------------------------------------------


def test_bare_image_needs_a_resolution(tmp_path):
    path = write_image(tmp_path / "floor.png", np.full((5, 6), 254))
    with pytest.raises(MapError, match="--resolution"):
        load_map(path)


def test_bare_image_with_resolution(tmp_path):
    pixels = np.full((5, 6), 254)
    pixels[0, 0] = 0  # top-left
    pixels[4, 5] = 205  # bottom-right
    grid = load_map(write_image(tmp_path / "floor.pgm", pixels), resolution=0.25)
    assert grid.origin == (0.0, 0.0) and grid.resolution == 0.25
    assert (grid.cols, grid.rows) == (6, 5)
    assert grid.cells[4, 0] == OCCUPIED and grid.cells[0, 5] == UNKNOWN
    assert grid.meta["name"] == "floor"
    assert any("trinary" in n for n in grid.meta["import_notes"])


def test_rgb_image_uses_the_first_channel(tmp_path):
    pixels = np.full((4, 4, 3), 254, np.uint8)
    pixels[1, 1] = (0, 255, 255)
    grid = load_map(write_image(tmp_path / "rgb.png", pixels), resolution=1.0)
    assert grid.cells[2, 1] == OCCUPIED and (grid.cells == OCCUPIED).sum() == 1


# -- Stage worlds -------------------------------------------------------------------------

# Dark-pixel box: rows 10..19, cols 5..24 of a 30 x 40 image; an L shape inside breaks the
# symmetry so a wrong rotation direction shows.
BBOX_R0, BBOX_C0, BBOX_ROWS, BBOX_COLS = 10, 5, 10, 20


def stage_bitmap() -> np.ndarray:
    img = np.full((30, 40), 255, np.uint8)
    img[BBOX_R0, BBOX_C0 + BBOX_COLS - 1] = 0  # top-right corner of the box
    img[BBOX_R0 + BBOX_ROWS - 1, BBOX_C0] = 0  # bottom-left corner of the box
    img[BBOX_R0 + 2 : BBOX_R0 + 8, BBOX_C0 + 3] = 90  # vertical bar of the L (<= 127: dark)
    img[BBOX_R0 + 7, BBOX_C0 + 3 : BBOX_C0 + 12] = 127  # its foot, to the right
    img[BBOX_R0 + 4, BBOX_C0 + 15] = 128  # just above Stage's threshold: free
    return img


def write_world(tmp_path: Path, floorplan: str, *, define_boundary: str = "boundary 0") -> Path:
    (tmp_path / "bitmaps").mkdir(exist_ok=True)
    write_image(tmp_path / "bitmaps" / "plan.png", stage_bitmap())
    text = f"""
# a comment
include "pioneer.inc"   # not here
resolution 0.02
window ( size [ 600 400 ] center [0 0] scale 10 )
define floorplan model
(
  color "gray30"
  {define_boundary}
  sensor( range [0 8] )  # nested blocks are fine
)
define silly position ( size [1 1 0.5] )
silly( name "ghost" pose [1 1 0 0] bitmap "bitmaps/ghost.png" )
floorplan
(
{floorplan}
)
silly( name "ghost2" pose [2 1 0 0] )
"""
    path = tmp_path / "test.world"
    path.write_text(text)
    return path


def expected_stage_cells(grid, size, pose, yaw_deg):
    """(expected occupied, ambiguous) per cell, by mapping each cell centre back to the
    bitmap in world coordinates: an independent statement of stretch + rotation + centring."""
    img = stage_bitmap()
    w, h = size
    sx, sy = w / BBOX_COLS, h / BBOX_ROWS
    rows, cols = np.mgrid[0 : grid.rows, 0 : grid.cols]
    wx = grid.origin[0] + (cols + 0.5) * grid.resolution - pose[0]
    wy = grid.origin[1] + (rows + 0.5) * grid.resolution - pose[1]
    a = math.radians(-yaw_deg)
    lx = math.cos(a) * wx - math.sin(a) * wy + w / 2  # metres from the box's left edge
    ly = h / 2 - (math.sin(a) * wx + math.cos(a) * wy)  # metres from the box's top edge
    fc, fr = lx / sx, ly / sy
    ambiguous = (np.abs(fc - np.round(fc)) < 1e-6) | (np.abs(fr - np.round(fr)) < 1e-6)
    c, r = np.floor(fc).astype(int), np.floor(fr).astype(int)
    inside = (c >= 0) & (c < BBOX_COLS) & (r >= 0) & (r < BBOX_ROWS)
    dark = img[BBOX_R0 : BBOX_R0 + BBOX_ROWS, BBOX_C0 : BBOX_C0 + BBOX_COLS] <= 127
    expected = np.zeros(grid.cells.shape, bool)
    expected[inside] = dark[r[inside], c[inside]]
    return expected, ambiguous


def dark_pixel_world_points(size, pose, yaw_deg):
    img = stage_bitmap()
    w, h = size
    sx, sy = w / BBOX_COLS, h / BBOX_ROWS
    r, c = np.nonzero(img[BBOX_R0 : BBOX_R0 + BBOX_ROWS, BBOX_C0 : BBOX_C0 + BBOX_COLS] <= 127)
    lx, ly = (c + 0.5) * sx - w / 2, h / 2 - (r + 0.5) * sy
    a = math.radians(yaw_deg)
    return (
        pose[0] + math.cos(a) * lx - math.sin(a) * ly,
        pose[1] + math.sin(a) * lx + math.cos(a) * ly,
    )


@pytest.mark.parametrize("yaw", [0.0, 90.0, 180.0, -90.0])
def test_stage_stretch_centring_and_rotation(tmp_path, yaw):
    size, pose = (11.0, 4.2), (3.0, -1.0)
    path = write_world(
        tmp_path,
        f'name "plan" bitmap "bitmaps/plan.png" size [11 4.2 0.5] pose [3 -1 0 {yaw}]',
    )
    grid = load_map(path)
    sx, sy = size[0] / BBOX_COLS, size[1] / BBOX_ROWS  # 0.55 and 0.42: not square
    assert grid.resolution == pytest.approx(min(sx, sy))
    # The dark box, not the 40 x 30 image, becomes size metres (within one cell).
    w, h = (grid.width_m, grid.height_m) if yaw % 180 == 0 else (grid.height_m, grid.width_m)
    assert size[0] <= w < size[0] + grid.resolution and size[1] <= h < size[1] + grid.resolution
    xmin, xmax, ymin, ymax = grid.extent
    # The size box is centred on the pose; the grid overshoots it by under one cell.
    assert abs((xmin + xmax) / 2 - pose[0]) < grid.resolution / 2
    assert abs((ymin + ymax) / 2 - pose[1]) < grid.resolution / 2
    expected, ambiguous = expected_stage_cells(grid, size, pose, yaw)
    got = grid.cells == OCCUPIED
    assert not ambiguous.all()
    np.testing.assert_array_equal(got[~ambiguous], expected[~ambiguous])
    assert set(np.unique(grid.cells)) <= {FREE, OCCUPIED}  # Stage has no unknown
    # No dark pixel is lost to the resampling.
    xs, ys = dark_pixel_world_points(size, pose, yaw)
    for x, y in zip(xs, ys, strict=True):
        assert grid.cells[grid.world_to_cell(x, y)] == OCCUPIED
    assert grid.meta["stage"]["scale_m_per_px"] == pytest.approx([sx, sy])


def test_stage_rotation_direction_is_counter_clockwise(tmp_path):
    # The right end of the L's foot, pixel (row 7, col 11) of the box, sits at local
    # (x, y) = (-5.5 + 11.5 * 0.55, 2.1 - 7.5 * 0.42) = (0.825, -1.05). A counter-clockwise
    # quarter turn takes it to (1.05, 0.825); a clockwise one would give (-1.05, -0.825).
    path = write_world(tmp_path, 'bitmap "bitmaps/plan.png" size [11 4.2] pose [0 0 0 90]')
    grid = load_map(path)
    assert grid.cells[grid.world_to_cell(1.05, 0.825)] == OCCUPIED
    assert grid.cells[grid.world_to_cell(-1.05, -0.825)] == FREE


def test_stage_boundary_default_comes_from_map_inc(tmp_path):
    path = write_world(tmp_path, 'bitmap "bitmaps/plan.png" size [11 4.2]', define_boundary="")
    (tmp_path / "test.world").write_text(
        path.read_text().replace("define floorplan model", "define unused model")
    )
    grid = load_map(path)
    ring = np.concatenate([grid.cells[[0, -1], :].ravel(), grid.cells[:, [0, -1]].ravel()])
    assert (ring == OCCUPIED).all()
    assert any("map.inc" in n for n in grid.meta["import_notes"])
    assert grid.meta["stage"]["boundary"] is True
    assert (grid.cells[1:-1, 1:-1] == FREE).any()


def test_stage_notes_say_what_was_ignored(tmp_path):
    grid = load_map(write_world(tmp_path, 'bitmap "bitmaps/plan.png" size [11 4.2]'))
    notes = " | ".join(grid.meta["import_notes"])
    assert "pioneer.inc" in notes and "ghost" in notes and "file missing" in notes
    assert "window" in notes and "resolution" in notes and "no pose" in notes
    assert grid.meta["name"] == "test"


def test_stage_prefers_the_floorplan_and_names_its_missing_bitmap(tmp_path):
    path = write_world(tmp_path, 'bitmap "bitmaps/nothere.png" size [11 4.2]')
    with pytest.raises(MapError, match=r"nothere\.png"):
        load_map(path)


def test_stage_resolution_override_keeps_thin_walls(tmp_path):
    path = write_world(tmp_path, 'bitmap "bitmaps/plan.png" size [11 4.2]')
    grid = load_map(path, resolution=1.0)
    assert grid.resolution == 1.0
    xs, ys = dark_pixel_world_points((11.0, 4.2), (0.0, 0.0), 0.0)
    for x, y in zip(xs, ys, strict=True):
        assert grid.cells[grid.world_to_cell(x, y)] == OCCUPIED


@pytest.mark.parametrize(
    ("floorplan", "word"),
    [
        ('bitmap "bitmaps/plan.png" size [11 4.2] pose [0 0 0 45]', "90"),
        ('bitmap "bitmaps/plan.png"', "size"),
        ('bitmap "bitmaps/plan.png" size [11]', "size"),
        ('bitmap "bitmaps/plan.png" size [-1 4]', "positive"),
        ('bitmap "bitmaps/plan.png" size [5000 4]', "2000"),
        ('bitmap "bitmaps/plan.png" size [11 4.2] pose [0 zero 0 0]', "pose"),
        ('size [11 4.2] name "nobitmap"', "ghost.png"),  # then the only bitmap is a ghost's
    ],
)
def test_stage_bad_worlds(tmp_path, floorplan, word):
    with pytest.raises(MapError, match=word):
        load_map(write_world(tmp_path, floorplan))


def test_stage_bitmap_without_dark_pixels(tmp_path):
    path = write_world(tmp_path, 'bitmap "bitmaps/white.png" size [11 4.2]')
    write_image(tmp_path / "bitmaps" / "white.png", np.full((8, 8), 255))
    with pytest.raises(MapError, match="dark"):
        load_map(path)


def test_stage_tolerates_unbalanced_syntax(tmp_path):
    write_image(tmp_path / "plan.png", stage_bitmap())
    path = tmp_path / "odd.world"
    path.write_text(') floorplan ( bitmap "plan.png" pose [1 2 0 0] size [ 11 4.2\n')
    grid = load_map(path)
    notes = " | ".join(grid.meta["import_notes"])
    assert "stray" in notes and "never closed" in notes and "unclosed" in notes


def test_stage_world_without_bitmap_models(tmp_path):
    path = tmp_path / "bare.world"
    path.write_text("floorplan ( size [10 10] )\nwindow ( scale 10 )\n")
    with pytest.raises(MapError, match="no floorplan"):
        load_map(path)


def test_not_a_stage_world(tmp_path):
    path = tmp_path / "empty.world"
    path.write_text("# nothing here\nresolution 0.02\n")
    with pytest.raises(MapError, match="Stage"):
        load_map(path)


# -- vector maps --------------------------------------------------------------------------


def write_vectormap(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "tiny.vectormap.txt"
    path.write_text(text)
    return path


BOX = """\
0,0, 2,0
2,0, 2,2
 2.000000, 2.000000, 0.000000, 2.000000
0,2,0,0
# a comment and a blank line

0.3,0.3,1.7,1.2
1.5,1.5,1.5,1.5
"""


def test_vectormap_rasterises_walls(tmp_path):
    grid = load_map(write_vectormap(tmp_path, BOX), resolution=0.1)
    assert grid.origin == pytest.approx((-0.5, -0.5))
    assert (grid.cols, grid.rows) == (30, 30)
    assert grid.meta["name"] == "tiny"
    for x, y in [(1.0, 0.0), (2.0, 1.0), (1.0, 2.0), (0.0, 1.0), (1.0, 0.3 + 0.7 * 0.9 / 1.4)]:
        assert grid.cells[grid.world_to_cell(x, y)] == OCCUPIED, (x, y)
    assert grid.cells[grid.world_to_cell(1.5, 1.5)] == OCCUPIED  # a zero-length segment
    assert grid.cells[grid.world_to_cell(0.5, 1.5)] == FREE
    assert grid.cells[grid.world_to_cell(-0.3, -0.3)] == FREE  # margin outside is free
    # The box is closed (4-connectivity, as a robot or the laser would need a gap).
    labels, _ = ndimage.label(grid.cells == FREE)
    assert labels[grid.world_to_cell(0.5, 1.5)] != labels[grid.world_to_cell(-0.3, -0.3)]


def test_vectormap_diagonal_wall_is_4_connected(tmp_path):
    grid = load_map(write_vectormap(tmp_path, "0,0,3.33,1.17\n"), resolution=0.1)
    _, n = ndimage.label(grid.cells == OCCUPIED)  # default structure: 4-connectivity
    assert n == 1


def test_vectormap_default_resolution(tmp_path):
    assert load_map(write_vectormap(tmp_path, BOX)).resolution == 0.05


@pytest.mark.parametrize(
    ("text", "word"),
    [("0,0,1,1\n0,0,1\n", "line 2"), ("0,0,a,1\n", "line 1"), ("# only\n\n", "no wall")],
)
def test_vectormap_bad_files(tmp_path, text, word):
    with pytest.raises(MapError, match=word):
        load_map(write_vectormap(tmp_path, text))


# -- load options -------------------------------------------------------------------------


def grid_from(rows: list[str], resolution: float = 0.05) -> OccupancyGrid:
    """'.' free, '#' occupied, '?' unknown; first string is the top row."""
    code = {".": FREE, "#": OCCUPIED, "?": UNKNOWN}
    cells = np.array([[code[ch] for ch in row] for row in rows], np.uint8)[::-1]
    return OccupancyGrid(cells, resolution)


def test_unknown_as_wall():
    grid = apply_load_options(grid_from(["?..", ".?#"]), unknown_as_wall=True)
    assert set(np.unique(grid.cells)) == {FREE, OCCUPIED}
    assert (grid.cells == OCCUPIED).sum() == 3


def test_close_gaps_closes_holes_but_not_doorways():
    # A 1-cell-thick wall with holes of 1 and 2 cells and a 6-cell doorway.
    row = "#" * 8 + "." + "#" * 8 + ".." + "#" * 8 + "." * 6 + "#" * 8
    grid = grid_from(["." * len(row)] * 6 + [row] + ["." * len(row)] * 6)
    closed = apply_load_options(grid, close_gaps_m=0.1)  # 2 cells at 0.05 m
    wall = closed.cells[6]
    assert wall[8] == OCCUPIED and (wall[17:19] == OCCUPIED).all()  # the holes are mended
    assert (wall[27:33] == FREE).all()  # the doorway stays open
    assert (closed.cells[grid.cells == OCCUPIED] == OCCUPIED).all()  # nothing is eroded
    assert wall[0] == OCCUPIED and wall[-1] == OCCUPIED  # not even at the array's edge
    assert (closed.cells[[0, 1, 2, 3, 9, 10, 11, 12]] == FREE).all()  # walls do not grow


def test_close_gaps_keeps_corridors_wider_than_twice_the_radius():
    rows = ["#" + "." * 5 + "#" + "." * 3 + "#"] * 12  # strips of 5 and 3 free cells
    closed = apply_load_options(grid_from(rows), close_gaps_m=0.1)
    assert (closed.cells[3:9, 1:6] == FREE).all()
    assert (closed.cells[3:9, 7:10] == OCCUPIED).all()


def test_thicken_dilates_by_a_disc():
    grid = grid_from(["." * 9] * 4 + ["....#...."] + ["." * 9] * 4)
    thick = apply_load_options(grid, thicken_m=0.1)  # 2 cells: offsets within 2.5 cells
    assert (thick.cells == OCCUPIED).sum() == 21  # 5 x 5 less its corners
    assert thick.cells[4, 6] == OCCUPIED and thick.cells[6, 6] == FREE
    assert (apply_load_options(grid, thicken_m=0.05).cells == OCCUPIED).sum() == 9  # 3 x 3
    tiny = apply_load_options(grid, thicken_m=0.01)
    assert (tiny.cells == OCCUPIED).sum() == 1
    assert any("under half a cell" in n for n in tiny.meta["import_notes"])


def test_options_order_unknown_then_close_then_thicken(tmp_path):
    pixels = np.full((9, 9), 254)
    pixels[4, 4] = 205
    path = write_image(tmp_path / "u.png", pixels)
    grid = load_map(path, resolution=0.05, unknown_as_wall=True, thicken_m=0.05)
    assert (grid.cells == OCCUPIED).sum() == 9  # the unknown cell became a wall, then grew
    assert grid.meta["load_options"]["thicken_m"] == 0.05


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"thicken_m": -1.0}, "thicken_m"),
        ({"close_gaps_m": float("nan")}, "close_gaps_m"),
        ({"resolution": 0.0}, "resolution"),
        ({"resolution": "0.05"}, "resolution"),
    ],
)
def test_bad_options(tmp_path, kwargs, word):
    path = write_image(tmp_path / "f.png", np.full((4, 4), 254))
    with pytest.raises(MapError, match=word):
        load_map(path, **kwargs)


# -- built-in maps ----------------------------------------------------------------------------


def test_builtin_maps_dir_is_the_repository_maps_folder(monkeypatch):
    monkeypatch.delenv("SODA_MAPS_DIR", raising=False)
    assert maps_dir() == Path(__file__).resolve().parents[1] / "maps"


def test_builtin_map_names_and_loading(tmp_path, monkeypatch):
    monkeypatch.setenv("SODA_MAPS_DIR", str(tmp_path))
    assert builtin_map_names() == []
    for name in ("zeta", "alpha"):
        save_ros(sample_grid(), tmp_path / f"{name}.yaml")
    assert builtin_map_names() == ["alpha", "zeta"]
    grid = load_map("zeta")
    assert grid.meta["name"] == "zeta" and grid.meta["source"] == str(tmp_path / "zeta.yaml")
    assert grid.meta["targets"] == sample_grid().meta["targets"]
    with pytest.raises(MapError, match="alpha, zeta"):
        load_map("nosuchmap")


# -- bad input ------------------------------------------------------------------------------


def bad_yaml_cases(tmp_path: Path) -> dict[str, tuple[str, str]]:
    write_image(tmp_path / "ok.pgm", np.full((4, 4), 254))
    return {
        "invalid yaml": ("image: [ok.pgm\nresolution: 0.1", "not valid YAML"),
        "not a mapping": ("- a\n- b\n", "mapping"),
        "no image": ("resolution: 0.1\n", "'image'"),
        "no resolution": ("image: ok.pgm\n", "'resolution'"),
        "text resolution": ("image: ok.pgm\nresolution: fine\n", "resolution"),
        "bool resolution": ("image: ok.pgm\nresolution: true\n", "resolution"),
        "tiny resolution": ("image: ok.pgm\nresolution: 0.0001\n", "outside"),
        "huge resolution": ("image: ok.pgm\nresolution: 20\n", "outside"),
        "image not text": ("image: 3\nresolution: 0.1\n", "image"),
        "origin text": ("image: ok.pgm\nresolution: 0.1\norigin: here\n", "origin"),
        "origin short": ("image: ok.pgm\nresolution: 0.1\norigin: [1]\n", "origin"),
        "origin rotated": ("image: ok.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", "rotated"),
        "negate 2": ("image: ok.pgm\nresolution: 0.1\nnegate: 2\n", "negate"),
        "thresh > 1": ("image: ok.pgm\nresolution: 0.1\noccupied_thresh: 3\n", "occupied_thresh"),
        "thresh order": (
            "image: ok.pgm\nresolution: 0.1\noccupied_thresh: 0.2\nfree_thresh: 0.5\n",
            "free_thresh",
        ),
        "soda not a mapping": ("image: ok.pgm\nresolution: 0.1\nsoda: 3\n", "soda"),
        "image missing": ("image: gone.pgm\nresolution: 0.1\n", "not found"),
    }


def test_bad_yaml_files(tmp_path):
    for case, (text, word) in bad_yaml_cases(tmp_path).items():
        path = tmp_path / "bad.yaml"
        path.write_text(text)
        with pytest.raises(MapError, match=word) as info:
            load_map(path)
        assert str(path) in str(info.value), case


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(MapError, match="not found"):
        load_map(tmp_path / "nowhere.yaml")
    with pytest.raises(MapError, match="directory"):
        load_map(tmp_path)


def test_not_an_image(tmp_path):
    path = tmp_path / "fake.png"
    path.write_text("this is not a PNG")
    with pytest.raises(MapError, match="image") as info:
        load_map(path, resolution=0.05)
    assert "fake.png" in str(info.value)


def test_truncated_image(tmp_path):
    path = write_image(tmp_path / "cut.png", np.random.default_rng(0).integers(0, 255, (64, 64)))
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(MapError, match="image"):
        load_map(path, resolution=0.05)


def test_unknown_extension(tmp_path):
    path = tmp_path / "floor.csv"
    path.write_text("1,2\n")
    with pytest.raises(MapError, match="extension"):
        load_map(path)


def test_binary_text_file(tmp_path):
    path = tmp_path / "bin.world"
    path.write_bytes(b"\xff\xfe\x00\x81floorplan")
    with pytest.raises(MapError, match="text"):
        load_map(path)


def test_no_free_space(tmp_path):
    path = write_image(tmp_path / "black.png", np.zeros((6, 6)))
    with pytest.raises(MapError, match="no free space"):
        load_map(path, resolution=0.1)
    with pytest.raises(MapError, match="no free space"):  # all unknown, made walls
        load_map(write_image(tmp_path / "grey.png", np.full((6, 6), 205)), resolution=0.1)
    nearly = np.zeros((6, 6))
    nearly[3, 3] = 254
    path = write_image(tmp_path / "one.png", nearly)
    assert (load_map(path, resolution=0.1).cells == FREE).sum() == 1
    with pytest.raises(MapError, match="no free space"):  # thickening eats the last cell
        load_map(path, resolution=0.1, thicken_m=0.1)


def test_absurd_sizes(tmp_path):
    path = write_image(tmp_path / "wide.png", np.full((10, 300), 254))
    with pytest.raises(MapError, match="2000"):
        load_map(path, resolution=8.0)
    with pytest.raises(MapError, match="outside"):
        load_map(path, resolution=11.0)
    with pytest.raises(MapError, match="outside"):
        load_map(path, resolution=0.0005)
    with pytest.raises(MapError, match="too large"):
        load_map(write_vectormap(tmp_path, "0,0,300,300\n"), resolution=0.01)
    with pytest.raises(MapError, match="too large"):
        read_image(path, max_pixels=100)


def test_errors_are_never_bare_library_exceptions(tmp_path):
    # Anything going wrong inside PIL or yaml comes out as MapError.
    (tmp_path / "a.pgm").write_bytes(b"P5\n10 10\n255\n\x00\x01")
    (tmp_path / "b.yaml").write_text("image: a.pgm\nresolution: 0.1\n")
    (tmp_path / "c.yaml").write_text("\tkey: [unclosed\n")
    for spec in ("a.pgm", "b.yaml", "c.yaml"):
        with pytest.raises(MapError):
            load_map(tmp_path / spec, resolution=0.1)


# -- the real maps in ../shared/maps ----------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "kwargs", "size_m", "tol"), REAL_MAPS, ids=[m[0] for m in REAL_MAPS]
)
def test_real_maps_load(name, kwargs, size_m, tol):
    folder = shared_maps_dir()
    grid = load_map(folder / name, **kwargs)
    assert grid.width_m == pytest.approx(size_m[0], abs=tol)
    assert grid.height_m == pytest.approx(size_m[1], abs=tol)
    assert grid.free_fraction() > 0.05
    assert grid.meta["source"] == str(folder / name)
    if kwargs.get("unknown_as_wall"):
        assert not (grid.cells == UNKNOWN).any()


def test_real_stage_worlds_report_what_they_ignored():
    folder = shared_maps_dir()
    grid = load_map(folder / "everything.world")
    notes = " | ".join(grid.meta["import_notes"])
    assert "hospital" in notes and "space_invader.png" in notes and "pioneer.inc" in notes
    # Willow's unknown background is grey 206, a level above ROS's 205: just free.
    notes = load_map(folder / "willow-full.pgm", resolution=0.1).meta["import_notes"]
    assert any("206" in n and "free threshold" in n for n in notes)
    willow = load_map(folder / "willow-erratic.world")
    assert willow.extent[0] == pytest.approx(-58.7, abs=0.1)  # centred on x = -29.35
    assert willow.extent[2] == pytest.approx(0.0, abs=0.1)  # centred on y = 27


def test_a_user_map_is_found_by_name_in_the_lab_data_folder(tmp_path, monkeypatch):
    """A map saved in the lab (DATA/maps/NAME.yaml) works by name for every soda command."""
    from soda.sim.mapio import user_map_names

    grid = load_map("tmaze")
    save_ros(grid, tmp_path / "maps" / "my_room.yaml")
    monkeypatch.setenv("SODA_DATA", str(tmp_path))
    assert user_map_names() == ["my_room"]
    back = load_map("my_room")
    np.testing.assert_array_equal(back.cells, grid.cells)
    assert back.meta["name"] == "my_room"
    with pytest.raises(MapError, match=r"not a user map in .*\(my_room\)"):
        load_map("their_room")
