"""CommonRoad integration: reader (hostile files), zones against an independent polygon test,
take-over replay and its collision classes, fitted bands, the commands; the recordings in
../shared/data/recorded when that folder exists."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("commonroad", extra="commonroad")

from hmhs.cli import main  # noqa: E402
from hmhs.errors import ConfigError  # noqa: E402
from hmhs.integrations.commonroad import bands as B  # noqa: E402
from hmhs.integrations.commonroad.model import PAPER_BANDS, TrackPath, derive_zones, scene_for  # noqa: E402
from hmhs.integrations.commonroad.reader import load  # noqa: E402
from hmhs.integrations.commonroad.replay import CLASSES, prepare, run_takeover, takeover_candidates  # noqa: E402

RECORDED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "recorded"
DT = 0.2


def _write_cross(path: Path, follower: bool = False, lone: bool = False, problem: bool = True,
                 static: bool = False) -> Path:
    """A crossing written with commonroad-io: car 10 northbound stops at the junction and waits
    (its recorded driver), car 11 eastbound crosses at 10 m/s, a pedestrian far away; with
    ``follower``, car 13 follows car 10 closely at its initial speed and never brakes; ``lone``:
    car 10 alone; ``problem``: with the planning problem; ``static``: a parked car across the
    northbound lane just beyond the junction, where car 10's path ends."""
    import shapely
    from commonroad.common.file_writer import CommonRoadFileWriter, FileFormat, OverwriteExistingFile
    from commonroad.common.util import Interval
    from commonroad.geometry.obstacle_shapes.circle_obstacle_shape import CircleObstacleShape
    from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import RectObstacleShape
    from commonroad.geometry.occupancy.rect_occupancy import RectOccupancy
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.scenario import Scenario, ScenarioID
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    def lane(i, start, end):
        start, end = np.array(start, float), np.array(end, float)
        d = (end - start) / np.linalg.norm(end - start)
        n = np.array([-d[1], d[0]])
        c = np.linspace(start, end, 11)
        return Lanelet(c + 1.75 * n, c, c - 1.75 * n, i)

    def obstacle(oid, xy0, heading, speeds, kind=ObstacleType.CAR, shape=None):
        d = np.array([np.cos(heading), np.sin(heading)])
        pos = [np.array(xy0, float)]
        for v in speeds[:-1]:
            pos.append(pos[-1] + v * DT * d)
        states = [CustomState(time_step=k, position=pos[k], velocity=float(speeds[k]), orientation=heading)
                  for k in range(len(speeds))]
        init = InitialState(time_step=0, position=pos[0], velocity=float(speeds[0]), orientation=heading,
                            acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)
        shape = shape or RectObstacleShape(width=1.8, length=4.5)
        return DynamicObstacle(oid, kind, shape, init, TrajectoryPrediction(Trajectory(1, states[1:]), shape))

    sc = Scenario(DT, ScenarioID(country_id="ZAM", map_name="Cross", map_id=1))
    net = LaneletNetwork()
    net.add_lanelet(lane(1, (-60, -1.75), (60, -1.75)))
    net.add_lanelet(lane(2, (1.75, -60), (1.75, 60)))
    sc.add_objects(net)
    v10 = np.concatenate([np.linspace(10, 0, 25), np.zeros(30), np.linspace(0, 10, 25)])
    sc.add_objects(obstacle(10, (1.75, -45.0), np.pi / 2, v10))
    if not lone:
        sc.add_objects(obstacle(11, (-45.0, -1.75), 0.0, np.full(80, 10.0)))
    sc.add_objects(obstacle(12, (30.0, 30.0), 0.0, np.full(80, 1.0), kind=ObstacleType.PEDESTRIAN,
                            shape=CircleObstacleShape(0.4)))
    if follower:
        sc.add_objects(obstacle(13, (1.75, -52.0), np.pi / 2, np.full(80, 10.0)))
    if static:
        from commonroad.scenario.obstacle import StaticObstacle

        at = InitialState(time_step=0, position=np.array([1.75, 3.0]), orientation=0.0, velocity=0.0,
                          acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)
        sc.add_objects(StaticObstacle(14, ObstacleType.PARKED_VEHICLE,
                                      RectObstacleShape(width=1.8, length=4.5), at))
    init = InitialState(time_step=0, position=np.array([1.75, -45.0]), velocity=10.0, orientation=np.pi / 2,
                        acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)
    goal = GoalRegion([CustomState(time_step=Interval(0, 79), position=RectOccupancy(
        rect_center=shapely.Point(1.75, 40.0), width=5.0, length=5.0, orientation=0.0))])
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no lanelet type": the default type is fine here
        problems = PlanningProblemSet([PlanningProblem(1, init, goal)] if problem else [])
        writer = CommonRoadFileWriter(sc, problems, "hmhs", "hmhs",
                                      "tests", set(), file_format=FileFormat.XML)
        writer.write_to_file(str(path), OverwriteExistingFile.ALWAYS)
    return path


@pytest.fixture(scope="module")
def cross(tmp_path_factory) -> Path:
    return _write_cross(tmp_path_factory.mktemp("cr") / "cross.xml")


def cli(capsys, monkeypatch, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["hmhs", *args])
    with pytest.raises(SystemExit) as info:
        main()
    out = capsys.readouterr()
    return int(info.value.code or 0), out.out, out.err


def test_reader_reads_tracks_and_prints_nothing(cross, capsys):
    sc = load(cross)
    assert capsys.readouterr() == ("", "")
    assert sc.dt == pytest.approx(DT) and sc.steps == 80
    kinds = {t.id: (t.kind, t.length, t.width) for t in sc.tracks}
    assert kinds == {10: ("car", 4.5, 1.8), 11: ("car", 4.5, 1.8), 12: ("pedestrian", 0.8, 0.8)}
    assert len(sc.problems) == 1 and sc.problems[0].goal_polygon is not None
    car = next(t for t in sc.tracks if t.id == 11)
    assert np.allclose(np.diff(car.xy[:, 0]), 10.0 * DT) and np.allclose(car.speed, 10.0)


@pytest.mark.parametrize("body", [
    b'<?xml version="1.0"?><!DOCTYPE c [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;&a;">]>'
    b'<commonRoad>&b;</commonRoad>',
    b'<?xml version="1.0"?>\n<!doctype commonRoad SYSTEM "file:///etc/passwd"><commonRoad/>',
    b'<?xml version="1.0"?><commonRoad timeStepSize="0.1"><unclosed></commonRoad>',
    b"not xml at all",
    b'<?xml version="1.0"?><commonRoad commonRoadVersion="2020a" timeStepSize="0.1" benchmarkID="x"/>',
], ids=["entity-bomb", "external-doctype", "malformed", "not-xml", "no-vehicle"])
def test_hostile_scenarios_are_one_line_exit_2(tmp_path, capsys, monkeypatch, body):
    bad = tmp_path / "bad.xml"
    bad.write_bytes(body)
    code, out, err = cli(capsys, monkeypatch, "commonroad", "run", str(bad), "--out", str(tmp_path / "o"),
                         "--no-figures")
    assert code == 2, err
    assert err.startswith("error: SCENARIO: ") and err.count("\n") == 1, err
    assert out == ""


@pytest.mark.parametrize("case", ["no-zone", "no-problem"])
def test_nothing_to_take_over_or_no_problem_is_one_line(tmp_path, capsys, monkeypatch, case):
    f = _write_cross(tmp_path / "s.xml", lone=case == "no-zone", problem=case != "no-problem")
    args = ["commonroad", "run", str(f), "--out", str(tmp_path / "o"), "--no-figures"]
    if case == "no-problem":
        args.append("--problem")
    code, out, err = cli(capsys, monkeypatch, *args)
    assert code == 2 and err.count("\n") == 1, err
    want = "no recorded vehicle crosses a conflict zone" if case == "no-zone" else "no planning problem"
    assert err.startswith("error: SCENARIO: ") and want in err, err
    assert out == ""


def test_size_cap_and_missing_file(tmp_path, cross):
    with pytest.raises(ConfigError, match="over the cap"):
        load(cross, limit=1000)
    with pytest.raises(ConfigError, match="SCENARIO: cannot read"):
        load(tmp_path / "nope.xml")


def test_zone_box_contains_every_contact_found_by_shapely(cross):
    """Independent check of the derived zones: random path coordinates whose true rectangles
    intersect according to shapely's polygon test lie inside a zone box."""
    from shapely.geometry import Polygon

    from hmhs.geometry import rectangle_corners

    sc = load(cross)
    tr = {t.id: t for t in sc.tracks}
    pe = TrackPath.from_samples(tr[10].xy, tr[10].heading)
    pa = TrackPath.from_samples(tr[11].xy, tr[11].heading)
    zones = derive_zones(pe, (4.5, 1.8), pa, (4.5, 1.8))
    assert [z.kind for z in zones] == ["crossing"]
    rng = np.random.default_rng(3)
    se, sa = rng.uniform(30, 60, 20000), rng.uniform(30, 60, 20000)
    ce = rectangle_corners(*pe.pose(se), 4.5, 1.8, 2.25)
    ca = rectangle_corners(*pa.pose(sa), 4.5, 1.8, 2.25)
    hits = np.array([Polygon(a).intersects(Polygon(b)) for a, b in zip(ce, ca, strict=True)])
    assert hits.sum() > 100
    z = zones[0]
    inside = (se >= z.ego[0]) & (se <= z.ego[1]) & (sa >= z.agent[0]) & (sa <= z.agent[1])
    assert np.all(inside[hits])
    # and the box is tight: within two grid steps of the contacts
    assert z.ego[0] > se[hits].min() - 0.9 and z.ego[1] < se[hits].max() + 0.9


def test_takeover_supervised_completes_unsupervised_collides_in_the_zone(cross):
    rec = prepare(load(cross))
    assert takeover_candidates(rec) == [10, 11]
    hm = run_takeover(rec, 10, supervisor="hmhs")
    none = run_takeover(rec, 10, supervisor="none")
    assert none.collision and none.collision_class == CLASSES[0] and none.collision_with == 11
    assert not hm.collision and hm.completed and hm.overrides > 0
    assert hm.time < hm.recorded_time  # faster than the recorded driver, who waited 6 s


def test_driver_leaving_its_estimate_falls_back_to_all_modes(cross):
    """Car 10 (an agent when car 11 is the ego) brakes to a stop, is estimated {b}, then sets off
    again: its speed leaves the band of {b}, it loses its detection (all modes) once; the
    mode-unaware run has nothing to fall back from."""
    rec = prepare(load(cross))
    assert run_takeover(rec, 11).estimate_fallbacks == 1
    assert run_takeover(rec, 11, detect=False).estimate_fallbacks == 0


def test_replayed_follower_rear_end_is_its_own_class(tmp_path):
    rec = prepare(load(_write_cross(tmp_path / "f.xml", follower=True)))
    ep = run_takeover(rec, 10, supervisor="hmhs")
    assert ep.collision and ep.collision_with == 13
    assert ep.collision_class == "rear-end by replayed follower"


def test_static_obstacle_is_read_and_its_contact_counted(tmp_path):
    sc = load(_write_cross(tmp_path / "s.xml", static=True))
    parked = next(t for t in sc.tracks if t.id == 14)
    assert parked.kind == "static parkedVehicle" and not parked.is_vehicle and len(parked.steps) == sc.steps
    ep = run_takeover(prepare(sc), 10, supervisor="none")
    assert ep.collision_with in (11, 14)  # the zone first, or the parked car
    ep = run_takeover(prepare(sc), 10, supervisor="hmhs")
    assert ep.collision and ep.collision_with == 14 and ep.collision_class == CLASSES[4]


def test_fitted_bands_cover_and_pass_def10_thresholds():
    rng = np.random.default_rng(0)
    acc = np.concatenate([rng.normal(0, 0.3, 5000), rng.normal(1.2, 0.4, 800), rng.normal(-1.5, 0.5, 800)])
    b = B.fit_bands(acc, coverage=0.98)
    cov = B.coverage(acc, b)
    assert cov["outside_every_band"] <= 0.02 + 1e-9
    assert b.beta[2] < 0 == b.beta[1] < b.beta[0]
    from hmhs.integrations.commonroad.model import Zone

    s = scene_for(["x"], [(Zone((0.0, 1.0), (0.0, 1.0), "crossing"),)], b, 20.0, 20.0, DT)
    s.detection_rule(0)  # thresholds checked against Def. 10 (i) by the scene
    assert B.coverage(acc, PAPER_BANDS)["outside_every_band"] > cov["outside_every_band"]


def test_a_flagged_agent_keeps_the_envelope_in_a_rebuilt_scene():
    from hmhs.integrations.commonroad.model import Zone

    zone = (Zone((0.0, 1.0), (0.0, 1.0), "crossing"),)
    s = scene_for(["x", "y"], [zone, zone], PAPER_BANDS, 20.0, 20.0, DT, distrusted=[True, False])
    assert set(s.accel_bounds[0].values()) == {PAPER_BANDS.envelope}
    assert s.accel_bounds[1][frozenset("acb")] == (-1.0, 1.0)


def test_def10_check_on_a_chain_driver(cross):
    """Car 10 brakes, waits, then accelerates again: the labels go back along the chain (b -> a),
    which the chain model excludes; before that the estimate never excludes the labelled mode."""
    d = B.check_drivers(load(cross), PAPER_BANDS)
    assert d["def10_chain_excluded_steps"] == 0 and d["def10_chain_steps"] > 0
    assert d["def10_excluded_steps"] > 0  # after the return to a


def test_commands_run_import_evaluate_resume(cross, tmp_path, capsys, monkeypatch):
    code, out, err = cli(capsys, monkeypatch, "commonroad", "run", str(cross), "--out", str(tmp_path / "r"))
    assert code == 0, err
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["none"]["collision_class"] == CLASSES[0] and not summary["hmhs"]["collision"]
    assert (tmp_path / "r" / "takeover.png").stat().st_size > 10_000
    scene = tmp_path / "scene.toml"
    code, out, err = cli(capsys, monkeypatch, "commonroad", "import", str(cross), "--out", str(scene))
    assert code == 0, err
    for args in (["check", str(scene)],
                 ["run", "--config", str(scene), "--duration", "5", "--no-figures", "--out",
                  str(tmp_path / "c")],
                 ["evaluate", "--config", str(scene), "--episodes", "4", "--duration", "2", "--no-progress",
                  "--out", str(tmp_path / "ce")]):
        code, out, err = cli(capsys, monkeypatch, *args)
        assert code == 0, err
    code, _, err = cli(capsys, monkeypatch, "commonroad", "import", str(cross), "--out", str(scene))
    assert code == 2 and "--force" in err
    ev = ["commonroad", "evaluate", str(cross), "--out", str(tmp_path / "e"), "--chunk-size", "1",
          "--no-progress"]
    code, out, err = cli(capsys, monkeypatch, *ev)
    assert code == 0, err
    m1 = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert m1["episodes"] == 2
    assert m1["supervisors"]["none"]["all"]["by_class"][CLASSES[0]] >= 1
    assert m1["supervisors"]["hmhs-fitted"]["all"]["by_class"][CLASSES[0]] == 0
    for name in ("chunk-000001.parquet", "chunk-000001.parquet.sha256"):  # as if interrupted
        (tmp_path / "e" / "chunks" / name).unlink()
    code, out, err = cli(capsys, monkeypatch, *ev, "--resume")
    assert code == 0, err
    m2 = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert m2["supervisors"] == m1["supervisors"]


def test_planning_problem_episode(cross, tmp_path, capsys, monkeypatch):
    """The problem's ego drives its lanelet route (lanelet 2, northbound) from car 10's start: car
    10 is its recorded driver and leaves the replay; unsupervised it hits car 11 in the zone."""
    from hmhs.integrations.commonroad.replay import run_problem, with_problem

    rec = prepare(load(cross))
    rec2, recorded = with_problem(rec, rec.scenario.problems[0])
    assert recorded == 10 and 10 not in rec2.tracks
    hm = run_problem(rec, rec.scenario.problems[0])
    none = run_problem(rec, rec.scenario.problems[0], supervisor="none")
    assert none.collision and none.collision_with == 11 and none.collision_class == CLASSES[0]
    assert not hm.collision and hm.completed and hm.time_lost < 0
    code, out, err = cli(capsys, monkeypatch, "commonroad", "run", str(cross), "--problem", "--ego", "10",
                         "--out", str(tmp_path / "p"))
    assert code == 2 and err.startswith("error: --ego: not with --problem"), err


@pytest.mark.skipif(not RECORDED.is_dir(), reason="../shared/data/recorded absent")
def test_recordings_load_and_one_takeover():
    files = sorted(RECORDED.glob("*.xml"))
    assert len(files) == 3
    sc = load(RECORDED / "DEU_AachenBendplatz-1_90_T-300.xml")
    assert sc.dt == pytest.approx(0.2) and len(sc.vehicles) == 21
    assert sum(not t.is_vehicle for t in sc.tracks) == 8  # 5 pedestrians, 3 bicycles: kept, not dropped
    rec = prepare(sc)
    cands = takeover_candidates(rec)
    assert 10010 in cands
    fitted = B.fit_bands(B.accelerations(sc))
    hm = run_takeover(rec, 10010, bands=fitted)
    none = run_takeover(rec, 10010, supervisor="none")
    assert none.collision and not hm.collision and hm.completed
