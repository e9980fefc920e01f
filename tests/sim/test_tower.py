"""The tower of blocks (Valencia 1996, section 5): gripper, block detection, wrist alignment, a whole tower."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from estim_cli import main
from sim.workcell import Workcell
from sim.workcell.block_vision import BlockBlob, find_blocks
from sim.workcell.blocks import GRIPPER_URDF, BlockScene, BlockSpec
from sim.workcell.measure import GridSpec
from sim.workcell.tower import yaw_difference_rad

COARSE = GridSpec(shape=(3, 9, 4), spacing_m=0.1, origin_world=(0.25, -0.4, 0.05))


@pytest.fixture()
def scene():
    with Workcell(urdf_path=str(GRIPPER_URDF)) as cell:
        yield BlockScene(cell, 3, np.random.default_rng(3))


def _hover_over(scene: BlockScene, k: int, height_m: float, yaw: float = math.pi / 2) -> np.ndarray:
    """Test set-up only (truth): the end point `height_m` above block k's top."""
    cell = scene.cell
    p = scene.block_poses()[k]
    cell.gripper_yaw_rad = yaw
    q = cell.geometry.inverse_kinematics(np.array([p[0], p[1], 2 * p[2] + height_m]), yaw)
    cell.set_joints(cell.command(q))
    return q


def test_the_grasp_holds_a_lifted_block_and_release_drops_it(scene):
    cell = scene.cell
    q = _hover_over(scene, 0, 0.05)
    assert scene.grasp() is None  # nothing touched: no grasp
    while scene.touching() is None:  # down 0.5 mm at a time until the pad touches
        q[0] -= 0.0005
        cell.set_joints(cell.command(q))
    block = scene.grasp()
    assert block == scene.block_ids[0]
    z0 = scene.block_poses()[0, 2]
    q[0] += 0.1
    cell.set_joints(cell.command(q))
    scene.follow()
    scene.settle(1.0)  # a second of gravity: the constraint holds it
    assert scene.block_poses()[0, 2] == pytest.approx(z0 + 0.1, abs=0.002)
    assert scene.pad_gap_m(block) < 0.002
    scene.release()
    assert scene.block_poses()[0, 2] == pytest.approx(scene.spec.height_m / 2, abs=0.001)  # back on the table


def test_block_detection_finds_the_true_blob_centres_within_a_pixel(scene):
    cell = scene.cell
    cell.set_joints(cell.command(np.array([0.45, -1.9, 1.2])))  # the arm out of the way
    from sim.workcell.tower import BlockEyes

    eyes = BlockEyes(cell)
    half = np.array(scene.spec.half_extents_m)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    for k, (x, y, z, yaw) in enumerate(scene.block_poses()):
        R = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        pts = corners @ R.T + [x, y, z]
        for i, cam in enumerate(cell.cameras):
            uv = cam.project(pts)  # distortion included
            hull = uv[ConvexHull(uv).vertices]
            xs, ys = hull[:, 0], hull[:, 1]
            x1, y1 = np.roll(xs, -1), np.roll(ys, -1)
            cr = xs * y1 - x1 * ys
            true_c = np.array([((xs + x1) * cr).sum(), ((ys + y1) * cr).sum()]) / (3.0 * cr.sum())
            box = tuple(int(v) for v in (*np.floor(uv.min(axis=0)), *np.ceil(uv.max(axis=0))))
            found = eyes.blobs_near(i, box, margin=15)
            blob = min(found, key=lambda b: np.linalg.norm(b.centre_uv_px - true_c))
            assert np.linalg.norm(blob.centre_uv_px - true_c) < 1.0, (k, i, blob.centre_uv_px, true_c)
            assert abs(blob.top_v_px - uv[:, 1].min()) < 2.0  # a sharp corner: the threshold trims its tip


@pytest.fixture(scope="module")
def coarse_network():
    from sim.workcell.tower import measure_network

    return measure_network(0, COARSE)


def _top_corners(pose: np.ndarray, spec: BlockSpec) -> np.ndarray:
    """Truth (tests only): the four corners of a block's top face, in order round it [m]."""
    x, y, z, yaw = pose
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    c = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * 0.5 * spec.side_m @ R.T + [x, y]
    return np.column_stack([c, np.full(4, z + 0.5 * spec.height_m)])


def test_sub_pixel_edges_on_pixel_integrating_images_follow_the_projected_truth(scene):
    """The top edges from A of each block, fitted to the grey levels of a pixel-integrating window
    (`BlockEyes.fine`), against the projected truth (the edge's chord over its middle): a fraction of the
    binary edge's error."""
    from sim.workcell.block_vision import wrap_line_angle
    from sim.workcell.tower import BlockEyes

    cell = scene.cell
    cell.set_joints(cell.command(np.array([0.45, -1.9, 1.2])))
    eyes = BlockEyes(cell)
    images = eyes.full()
    fine_err, binary_err = [], []
    for pose in scene.block_poses():
        tc = _top_corners(pose, scene.spec)
        for i, cam in enumerate(cell.cameras):
            uv = cam.project(tc)
            centre = cam.project(pose[:3])
            coarse = min(find_blocks(images[i]), key=lambda b: np.linalg.norm(b.centre_uv_px - centre))
            fine = eyes.fine(i, coarse)
            a = int(np.argmin(uv[:, 1]))
            for nb in ((a - 1) % 4, (a + 1) % 4):
                p, q = cam.project(tc[a] + 0.15 * (tc[nb] - tc[a])), cam.project(tc[a] + 0.85 * (tc[nb] - tc[a]))
                true = math.atan2(q[1] - p[1], q[0] - p[0])
                if abs(wrap_line_angle(true)) > math.radians(60.0):
                    continue  # a steep edge runs into the box's vertical edge (the task leaves it to others)
                for blob, errs in ((fine, fine_err), (coarse, binary_err)):
                    errs.append(min(abs(math.degrees(wrap_line_angle(e - true))) for e in blob.edge_angles_rad))
                assert all(s > 0 for s in fine.edge_sigma_rad)
    assert len(fine_err) >= 6
    assert max(fine_err) < 0.6 and np.median(fine_err) < 0.2, fine_err  # measured: 0.05 median over 25 scenes
    assert np.median(binary_err) > 3 * np.median(fine_err), (binary_err, fine_err)


def test_the_heading_field_reads_a_lines_image_angle_both_ways():
    """Fitted to LED-line sightings at several headings (as `measure_network` takes them: nodes where the
    end point stays while the wrist turns), the field gives the image angle of a horizontal line of any
    heading anywhere, and back the heading from an angle (truth: the cameras)."""
    from sim.workcell.block_vision import wrap_line_angle
    from sim.workcell.cameras import default_cameras
    from sim.workcell.tower import HeadingField

    rng = np.random.default_rng(0)
    xs, ys, zs = np.meshgrid(np.arange(0.25, 0.46, 0.05), np.arange(-0.4, 0.41, 0.05), np.arange(0.02, 0.41, 0.05),
                             indexing="ij")
    nodes = np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()])
    headings = np.radians(np.arange(0.0, 180.0, 30.0))
    for cam in default_cameras():
        rows = []
        for k, p in enumerate(nodes):
            for psi in headings:
                h = 0.025 * np.array([math.cos(psi), math.sin(psi), 0.0])
                a, b = cam.project(np.array([p + h, p - h])) + rng.normal(0.0, 0.3, (2, 2))
                d = a - b
                rows.append((*(0.5 * (a + b)), math.atan2(d[1], d[0]), psi, float(np.linalg.norm(d)), k))
        r = np.array(rows)
        field = HeadingField.fit(r[:, :2], r[:, 2], r[:, 3], r[:, 4], r[:, 5])
        errs = []
        for x, y, psi in [(0.3, -0.25, 0.2), (0.36, 0.0, 1.0), (0.42, 0.25, 2.5), (0.3, 0.2, -0.7)]:
            p = np.array([x, y, 0.03])
            h = 0.001 * np.array([math.cos(psi), math.sin(psi), 0.0])
            a, b = cam.project(np.array([p + h, p - h]))
            true = math.atan2(a[1] - b[1], a[0] - b[0])
            uv = 0.5 * (a + b)
            errs.append(abs(math.degrees(wrap_line_angle(field.angle_at(uv, psi) - true))))
            back = field.heading(uv, true)  # the heading modulo a half turn
            assert abs(math.degrees(wrap_line_angle(back - psi))) < 0.5 / max(abs(field.gain(uv, psi)), 0.3)
        assert max(errs) < 0.4, errs  # deg; a sighting's own noise is about 1.5 deg


# (scene seed, block): block 1 of scene 3; block 0 of scene 2, whose far corner in the left image is an obtuse
# one that the threshold trims into a flat run: its "edge" from A used to come out exactly horizontal (45 deg
# off the block's edge; towers had 10-35 deg yaw outliers from such corners)
@pytest.mark.parametrize("scene_seed, k", [(3, 1), (2, 0)])
def test_the_wrist_turns_to_the_heading_of_the_blocks_edges(coarse_network, scene_seed, k):
    from sim.workcell.plant import WorkcellPlant
    from sim.workcell.tower import BlockEyes, TowerTask

    with Workcell(urdf_path=str(GRIPPER_URDF)) as cell:
        scene = BlockScene(cell, 3, np.random.default_rng(scene_seed))
        task = TowerTask.__new__(TowerTask)  # the wrist alone, on this scene (it uses pixels and the wrist only)
        task.cell, task.scene, task.eyes, task.recorder, task.cycles = cell, scene, BlockEyes(cell), None, []
        task.tn, task.headings = coarse_network, []
        task.rng = np.random.default_rng(0)
        task.plant = WorkcellPlant(cell, "rendered", task.rng)
        cell.set_joints(cell.command(np.array([0.45, -1.9, 1.2])))
        images = task.eyes.full()
        pose = scene.block_poses()[k]
        top = np.array([pose[0], pose[1], 2 * pose[2]])
        pair = [task.eyes.fine(i, min(find_blocks(images[i]), key=lambda b: np.linalg.norm(b.centre_uv_px
                                                                                           - cam.project(top))))
                for i, cam in enumerate(cell.cameras)]  # block k's blobs (test set-up: truth picks them)
        assert all(abs(e) > 1e-6 for b in pair for e in b.edge_angles_rad)  # no flat run taken for an edge
        q = _hover_over(scene, k, 0.02)
        est = task.align_wrist(q, (pair[0], pair[1]))
        used = [e for e in est.edges if e[4]]
        assert len(used) >= 2 and math.degrees(est.spread_rad) < 1.0, est.edges
        world = yaw_difference_rad(cell.gripper_yaw_rad, pose[3], scene.spec)  # LED line against the edge, mod 90
        assert abs(math.degrees(world)) < 1.0
        assert all(d is not None for d in task.leds_seen())  # the heading kept is one both cameras see


def test_yaw_errors_are_taken_modulo_the_square_top():
    spec = BlockSpec()
    assert spec.half_extents_m[0] == spec.half_extents_m[1]  # a square top
    assert spec.yaw_symmetry_rad == pytest.approx(math.pi / 2)
    for a, b, want in [(0.1, 0.0, 0.1), (math.pi / 2 + 0.05, 0.0, 0.05), (0.0, math.pi / 2 - 0.02, 0.02),
                       (-math.pi + 0.03, 0.0, 0.03), (math.pi / 4 + 0.01, 0.0, -math.pi / 4 + 0.01)]:
        assert yaw_difference_rad(a, b, spec) == pytest.approx(want, abs=1e-12)


def test_the_vertical_field_follows_the_image_of_a_vertical_line():
    """Fitted to stacks of points that differ only in the column (as the measured grid's nodes do), the field
    carries a point of the tower's top up its vertical, though the lens bends it (truth: the cameras)."""
    from sim.workcell.cameras import default_cameras
    from sim.workcell.tower import VerticalField

    cams = default_cameras()
    xs, ys, zs = np.meshgrid(np.arange(0.25, 0.46, 0.05), np.arange(-0.4, 0.41, 0.05), np.arange(0.05, 0.41, 0.05),
                             indexing="ij")
    q = np.column_stack([zs.ravel(), xs.ravel(), ys.ravel()])  # stand-in motor counts: (column, two others)
    rng = np.random.default_rng(0)
    for cam in cams:
        uv = cam.project(np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()])) + rng.normal(0, 0.1, (q.shape[0], 2))
        field = VerticalField.fit(uv, q)
        straight = []
        for x, y in [(0.3, -0.25), (0.36, 0.0), (0.42, 0.25)]:
            low, high = cam.project(np.array([[x, y, 0.045], [x, y, 0.11]]))
            assert field.u_at(low, high[1]) == pytest.approx(high[0], abs=0.25)  # px
            straight.append(abs(low[0] - high[0]))
        assert max(straight) > 2.0  # the verticals are tilted: "the same u" would be off by pixels


@pytest.mark.slow
def test_a_tower_of_three_blocks_from_pixels_and_motor_counts(coarse_network):
    from sim.workcell.tower import build_tower

    run = build_tower(3, 1, network=coarse_network)
    assert run.completed, run.failure
    assert run.failure == run.failure_kind == "" and run.failure_block is None
    # the limits of the full grid's towers (5 mm, 5 deg) hold on this coarse grid too
    assert len(run.offset_mm) == 2 and run.within_limits, run
    assert all(c <= 6 for c in run.cycles)
    assert len(run.heading_sigma_rad) == 4 and max(run.heading_sigma_rad) < math.radians(1.0)


@pytest.fixture(scope="module")
def full_network():
    from sim.workcell.tower import measure_network

    return measure_network(0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 7])
def test_seeded_towers_of_four_on_the_full_grid_meet_the_limits(full_network, seed):
    """Two towers of 4 with the paper's grid, as ``estim jacnet tower`` builds them: every placed block within
    5 mm and 5 deg of the block below (measured over 50 fresh seeds: README)."""
    from sim.workcell.tower import build_tower

    run = build_tower(4, seed, network=full_network)
    assert run.completed and run.within_limits, run
    assert max(run.offset_mm) <= 5.0 and max(run.yaw_deg) <= 5.0


def test_a_missed_grasp_is_reported_with_its_block_and_stage(coarse_network, monkeypatch):
    from sim.workcell.tower import build_tower

    monkeypatch.setattr(BlockScene, "grasp", lambda self, contact_m=0.001: None)  # the suction fails
    run = build_tower(3, 1, network=coarse_network)
    assert not run.completed and not run.within_limits
    assert (run.failure_kind, run.failure_block, run.failure_stage) == ("grasp_missed", 2, "pick")
    assert run.failure.startswith("block 2, pick: ") and run.offset_mm == ()
    d = run.as_dict()
    assert (d["failure_kind"], d["failure_block"], d["failure_stage"]) == ("grasp_missed", 2, "pick")


def test_a_toppled_tower_is_reported_as_such(coarse_network, monkeypatch):
    """The release pushes the block off the tower (a stand-in for one that slid off): the truth sees the tower
    fall, the run stops there and says so."""
    from sim.workcell.tower import build_tower

    release = BlockScene.release

    def shove(self, settle_s=0.5):
        block = self.held
        release(self, settle_s)
        c = self.cell.client
        pos, orn = c.getBasePositionAndOrientation(block)
        c.resetBasePositionAndOrientation(block, (pos[0] + 0.06, pos[1], pos[2]), orn)
        self.settle(0.5)

    monkeypatch.setattr(BlockScene, "release", shove)
    run = build_tower(3, 1, network=coarse_network)
    assert not run.completed
    assert (run.failure_kind, run.failure_block, run.failure_stage) == ("tower_toppled", 2, "place")
    assert len(run.offset_mm) == 1 and run.offset_mm[0] > 25.0  # scored where it fell
    from sim.workcell.tower import TowerReport

    report = TowerReport((run,), 0.0, 0.0)
    assert report.failures == {"tower_toppled": 1} and report.as_dict()["failures"] == {"tower_toppled": 1}
    assert "[tower_toppled] block 2, place" in report.table()


@pytest.mark.slow
def test_cli_jacnet_tower_writes_the_json_keys_and_refuses_to_overwrite(tmp_path, capsys):
    from estim import recording

    out, rrd = tmp_path / "tower.json", tmp_path / "tower.rrd"
    assert main(["jacnet", "tower", "--blocks", "2", "--runs", "1", "--seed", "2", "--json", str(out),
                 "--rrd", str(rrd), "--quiet"]) == 0
    rows = recording.entity_data_rows(rrd)  # the recording reads back: images, blobs, LED line, blocks
    for cam in ("left", "right"):
        assert rows[f"/images/{cam}/image"] >= 2 and rows[f"/images/{cam}/blobs"] >= 2
        assert rows[f"/images/{cam}/led_line"] >= 1
    assert rows["/world/blocks"] >= 2 and rows["/world/arm/links"] >= 2 and rows["/world/arm/column"] >= 2
    views = {v.name: v for v in recording.blueprint_views(rrd)}  # the layout sent once the cell is known
    assert {"left camera", "right camera"} <= set(views)
    assert any(v.kind == "3D" and v.origin.strip("/") == "world" for v in views.values()), views
    d = json.loads(out.read_text())
    assert set(d) >= {"runs", "completion_rate"}
    assert set(d) >= {"within_limits_rate", "failures", "limits"}
    assert set(d["runs"][0]) >= {"seed", "completed", "blocks", "offset_mm", "yaw_deg", "failure", "failure_kind",
                                 "failure_block", "failure_stage", "within_limits", "outside_limits"}
    assert d["runs"][0]["blocks"] == 2 and len(d["runs"][0]["offset_mm"]) <= 1
    assert main(["jacnet", "tower", "--runs", "1", "--json", str(out)]) == 2  # exists, no --force
    assert "already exists" in capsys.readouterr().err
    assert main(["jacnet", "tower", "--blocks", "1", "--json", str(tmp_path / "x.json")]) == 2


def test_the_camera_turning_loop_centres_the_tip():
    from sim.workcell.pantilt import centre_on_tip, narrow_cameras

    base = narrow_cameras()
    with Workcell(cameras=base) as cell:
        for p in ([0.3, -0.25, 0.1], [0.42, 0.3, 0.3]):  # off the narrow cameras' start views
            q = cell.geometry.inverse_kinematics(np.array(p), cell.gripper_yaw_rad)
            cell.set_joints(cell.command(q))
            c = centre_on_tip(cell, base, tol_px=0.5)
            assert np.all(np.linalg.norm(c.offset_px, axis=1) < 0.5), c
            assert c.turns <= 20 and np.abs(c.angles_rad).max() > 0.01  # it did turn


def _blob(u0: int, v0: int, u1: int, v1: int) -> BlockBlob:
    hull = np.array([[u0, v1], [u1, v1], [u1, v0], [u0, v0]], dtype=float)
    return BlockBlob(np.array([0.5 * (u0 + u1), 0.5 * (v0 + v1)]), float(v0), hull, np.zeros(2), hull[2:], np.ones(2),
                     (u1 - u0 + 1) * (v1 - v0 + 1), (u0, v0, u1, v1), False)


def test_the_base_is_chosen_where_no_other_block_stands_behind_the_held_blocks():
    """`_clutter` counts the blobs along the image of the base's vertical, up by the tower's height and the hover:
    there the held block's blob would merge with theirs (a tower that failed so: a block set down beside it)."""
    from types import SimpleNamespace

    from sim.workcell.tower import VerticalField
    from sim.workcell.tower.run import _clutter

    upright = VerticalField(np.zeros(10), 0.0)  # verticals imaged as columns (slope 0)
    tn = SimpleNamespace(vertical=(upright, upright))
    base = _blob(300, 300, 327, 327)
    behind = _blob(310, 200, 337, 227)  # 100 px up, overlapping the base's columns
    aside = _blob(360, 200, 387, 227)  # as high, 30 px clear of them
    low = _blob(300, 340, 327, 367)  # in front of the base (below it in the image): never behind a held block
    far = _blob(300, 40, 327, 67)  # above a tower of 4 and the hover
    assert _clutter(tn, (base, base), ((base, aside, low, far), (base, aside)), 4, 40.0) == 0
    assert _clutter(tn, (base, base), ((base, behind), (base, aside)), 4, 40.0) == 1
    assert _clutter(tn, (base, base), ((base, behind), (base, behind)), 4, 40.0) == 2


@pytest.mark.slow
def test_a_tower_whose_held_blocks_would_meet_another_blocks_image_is_built_elsewhere():
    """Seed 203 with the network of seed 200: the block nearest the image's centre had another behind its
    tower in the right image; the held block's blob merged with it, and the centring set the block down
    beside the tower ("no contact"). The base is now chosen clear of it."""
    from sim.workcell.tower import build_tower, measure_network

    run = build_tower(4, 203, network=measure_network(200))
    assert run.completed and run.within_limits, run


@pytest.mark.parametrize("scene_seed", [5016, 5041])
def test_the_table_map_pairs_each_blocks_blobs_in_the_two_images(coarse_network, scene_seed):
    """The map is fitted 2 cm over the table, where the blocks' centres are (fitted 5 cm over it, it put the
    right blobs 15-19 px off, and nearest-first pairing crossed two blocks' blobs in these scenes: a tower
    that found 3 of its 4 blocks, and one that picked a block 2 cm off its centre)."""
    from sim.workcell.tower import BlockEyes
    from sim.workcell.tower.eyes import pair_blobs

    with Workcell(urdf_path=str(GRIPPER_URDF)) as cell:
        scene = BlockScene(cell, 4, np.random.default_rng([scene_seed, 42]))
        cell.set_joints(cell.command(np.array([0.45, -1.9, 1.2])))
        images = BlockEyes(cell).full()
        pairs = pair_blobs(coarse_network, find_blocks(images[0]), find_blocks(images[1]))
        assert len(pairs) == 4
        for pose in scene.block_poses():  # truth: each block's centre projected
            left, right = (cam.project(pose[:3]) for cam in cell.cameras)
            a, b = min(pairs, key=lambda p: np.linalg.norm(p[0].centre_uv_px - left))
            assert np.linalg.norm(a.centre_uv_px - left) < 1.0 and np.linalg.norm(b.centre_uv_px - right) < 1.0
            assert np.linalg.norm(coarse_network.table_map(a.centre_uv_px)[0] - b.centre_uv_px) < 5.0
