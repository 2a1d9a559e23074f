"""SUMO on networks hmhs did not draw: scenarios, zones, SUMO's own junction foes, bad input.

Networks: made here by SUMO's own ``netgenerate`` (a grid and a spider), the two converted real
networks of ``../shared/data/sumo`` (skipped when absent), and the shipped four-way junction
through the general path. Zones are cross-checked as in ``test_sumo_network`` (rotated
rectangles, separating axes); SUMO's junction request (``<request foes>``) and its per-step
``vehicle.getJunctionFoes`` are the independent reference for which conflicts exist.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import require_extra

require_extra("libsumo", extra="sumo")
require_extra("sumolib", extra="sumo")

from hmhs.errors import ConfigError  # noqa: E402
from hmhs.integrations.sumo.episode import SumoSession, sample_episode  # noqa: E402
from hmhs.integrations.sumo.network import NET_FILE, ROUTE_FILE  # noqa: E402
from hmhs.integrations.sumo.scenario import (  # noqa: E402
    junction_foes,
    read_net,
    scenario_from_network,
    vtype_document,
)
from hmhs.integrations.sumo.supervision import fourway_setup, scenario_setup  # noqa: E402
from tests.test_sumo_network import _overlap, _rects  # noqa: E402

SEED = 20261224
# ../shared/data next to the repository (CI); HMHS_SHARED_DATA points elsewhere (a worktree)
REAL = Path(os.environ.get("HMHS_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared"
            / "data") / "sumo"


def _netgenerate(out: Path, *args: str) -> Path:
    import sumo

    exe = os.path.join(sumo.SUMO_HOME, "bin", "netgenerate")
    subprocess.run([exe, *args, "--default-junction-type", "priority", "--no-turnarounds", "true",
                    "-o", str(out)], check=True, capture_output=True, timeout=60)
    return out


@pytest.fixture(scope="module")
def nets(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("nets")
    out = {
        "grid": _netgenerate(d / "grid.net.xml", "--grid", "--grid.number", "3", "--grid.length", "150"),
        "spider": _netgenerate(d / "spider.net.xml", "--spider", "--spider.arm-number", "5",
                               "--spider.circle-number", "2", "--spider.space-radius", "80"),
    }
    for name in ("DEU_AachenHeckstrasse", "DEU_MONAMerge"):
        if (REAL / f"{name}.net.xml").is_file():
            out[name] = REAL / f"{name}.net.xml"
    (d / "vt.rou.xml").write_bytes(vtype_document(ROUTE_FILE))
    out["vtypes"] = d / "vt.rou.xml"
    return out


def _setup(nets, name, **kw):
    if name not in nets:
        pytest.skip(f"{name}: ../shared/data/sumo absent")
    sc = scenario_from_network(nets[name], **kw).with_sumo_routes(nets["vtypes"])
    return sc, scenario_setup(sc, 0.1)


@pytest.mark.parametrize("name", ["grid", "spider", "DEU_AachenHeckstrasse", "DEU_MONAMerge"])
def test_every_sumo_foe_connection_of_the_ego_is_a_foe_route_or_can_never_touch(nets, name):
    sc, st = _setup(nets, name)
    net = read_net(sc.net_file)
    lanes = [net.getEdge(e).getLane(i) for e, i in zip(sc.ego.edges, sc.ego.lanes, strict=True)]
    pairs = {(f.getFromLane().getID(), f.getToLane().getID())
             for a, b in zip(lanes, lanes[1:], strict=False)
             for f in junction_foes(net, next(c for c in a.getOutgoing() if c.getToLane() is b))}
    assert pairs and sc.junctions
    routes = {}
    for f in sc.foes:
        ls = [net.getEdge(e).getLane(i).getID() for e, i in zip(f.edges, f.lanes, strict=True)]
        for p in zip(ls, ls[1:], strict=False):
            routes.setdefault(p, f.id)
    supervised = set(st.foe_routes)
    for p in pairs:
        assert p in routes, p  # a foe route drives every SUMO foe connection
        assert routes[p] in supervised or routes[p] in st.dropped
    assert len(st.foe_routes) + len(st.dropped) == len(sc.foes)


@pytest.mark.parametrize("name", ["grid", "spider", "DEU_AachenHeckstrasse", "DEU_MONAMerge"])
def test_zones_contain_every_overlap_of_the_bodies(nets, name):
    sc, st = _setup(nets, name)
    rng = np.random.default_rng(SEED)
    print("seed", SEED)
    ego = st.paths["ego"]
    checked = 0
    for route, z in zip(st.foe_routes, st.zones, strict=True):
        foe = st.paths[route]
        n = 60_000
        # fronts around the zone (and beyond it, up to the merge length on a shared lane)
        s0 = rng.uniform(max(5.0, z.ego[0] - 15.0), min(ego.length, z.ego[1] + 15.0), n)
        s1 = rng.uniform(max(5.0, z.agent[0] - 15.0), min(foe.length, z.agent[1] + 15.0), n)
        shared = [ln for ln in foe.lanes if ln in ego.lanes]
        if shared:  # a merge: the zone covers the join up to 30 m past it, not car following
            j0 = ego.offsets[ego.lanes.index(shared[0])]
            j1 = foe.offsets[foe.lanes.index(shared[0])]
            keep = (s0 <= j0 + 30.0) & (s1 <= j1 + 30.0)
            s0, s1 = s0[keep], s1[keep]
        hit = _overlap(_rects(ego, s0, 5.0, 1.8), _rects(foe, s1, 5.0, 1.8))
        inside = (z.ego[0] <= s0) & (s0 <= z.ego[1]) & (z.agent[0] <= s1) & (s1 <= z.agent[1])
        assert np.all(inside[hit]), (route, s0[hit & ~inside][:3], s1[hit & ~inside][:3], z)
        checked += int(hit.sum())
    assert checked > 500  # not vacuous
    for route in st.dropped:  # SUMO lists it as a foe, but the bodies never touch: none overlap
        foe = st.paths[route]
        n = 100_000
        s0, s1 = rng.uniform(5.0, ego.length, n), rng.uniform(5.0, foe.length, n)
        assert not _overlap(_rects(ego, s0, 5.0, 1.8), _rects(foe, s1, 5.0, 1.8)).any(), route


def test_spider_route_meets_foes_at_two_junctions_and_grid_has_a_merge(nets):
    sc, st = _setup(nets, "spider")
    assert len(sc.junctions) == 2
    sc, st = _setup(nets, "grid")
    merges = [f for f in sc.foes if f.edges[-1] == sc.ego.edges[-1]]
    assert merges, sc.foes
    z = st.zones[st.foe_routes.index(merges[0].id)]
    assert z.ego[1] - z.ego[0] > 30.0  # the merge zone runs on along the shared lane


def test_merge_network_derives_the_merge_zone(nets):
    sc, st = _setup(nets, "DEU_MONAMerge")
    assert sc.multilane and len(sc.foes) == 1
    foe = st.paths[st.foe_routes[0]]
    assert foe.lanes[-1] == st.paths["ego"].lanes[-1]  # the foe's lane joins the ego's


@pytest.mark.parametrize("name", ["grid", "spider", "DEU_AachenHeckstrasse", "DEU_MONAMerge"])
def test_episodes_sumo_junction_foes_all_covered_and_hmhs_no_collision_in_model(nets, name):
    sc, st = _setup(nets, name)
    session = SumoSession(0.1, zones_end=st.zones_end, setup=st, junction_check=True)
    rng = np.random.default_rng(SEED)
    reported = 0
    for _ in range(3):
        ep = sample_episode(rng, st.speed_factors, 15.0, st.spawn)
        for kind in ("hmhs", "none"):
            ctl = st.controller(kind)
            rec = session.run(ep, ctl, st.driver)
            jc = rec.info["junction_check"]
            assert jc["uncovered"] == 0 and jc["unknown_foe"] == 0, jc
            reported += jc["conflicts"]
            assert np.all(np.isfinite(rec.x))
            if kind == "hmhs" and rec.collision is not None:  # only with a foe outside its model
                assert ctl.flags.any() or any(e and e.get("in_capture") for e in rec.extra)
    assert reported > 0  # SUMO did report conflicts: the check is not vacuous


def test_shipped_junction_through_the_general_path(nets):
    sc = scenario_from_network(NET_FILE, ego_edges=("SC", "CN"))
    assert sc.junctions == ("C",)
    shipped = fourway_setup()
    assert sorted(f.edges for f in sc.foes) == sorted(f.edges for f in shipped.scenario.foes)
    st = scenario_setup(sc.with_sumo_routes(ROUTE_FILE), 0.1)
    by_edges = {f.edges: z for f, z in zip(st.scenario.foes, st.zones, strict=True)}
    for f, z in zip(shipped.scenario.foes, shipped.zones, strict=True):
        if f.id != "left_ns":  # straight crossings: no chord margin, the same zone either way
            assert by_edges[f.edges] == z


# --- bad input: one line naming the flag, exit 2, before any work -------------------------------


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hmhs", "sumo", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("case", ["missing", "not-xml", "unknown-edge", "no-connection", "no-conflict",
                                  "speeddev", "idm", "weak-decel", "routes-without-net"])
def test_bad_user_network_input_is_one_line_and_exit_2(nets, tmp_path, case):
    grid = str(nets["grid"])
    args = {"missing": ["--net", str(tmp_path / "nope.net.xml")],
            "not-xml": ["--net", str(tmp_path / "bad.net.xml")],
            "unknown-edge": ["--net", grid, "--ego-route", "B2B1,ZZ"],
            "no-connection": ["--net", grid, "--ego-route", "A0A1,C1C2"],
            "no-conflict": ["--net", grid, "--ego-route", "A0A1"],
            "speeddev": ["--net", grid, "--routes", str(tmp_path / "sd.rou.xml")],
            "idm": ["--net", grid, "--routes", str(tmp_path / "idm.rou.xml")],
            "weak-decel": ["--net", grid, "--routes", str(tmp_path / "decel.rou.xml")],
            "routes-without-net": ["--routes", str(ROUTE_FILE)]}[case]
    flag = {"missing": "--net", "not-xml": "--net", "unknown-edge": "--ego-route",
            "no-connection": "--ego-route", "no-conflict": "--ego-route", "speeddev": "--routes",
            "idm": "--routes", "weak-decel": "--routes", "routes-without-net": "--routes"}[case]
    (tmp_path / "bad.net.xml").write_text("this is not xml <")
    text = ROUTE_FILE.read_text()
    (tmp_path / "sd.rou.xml").write_text(text.replace('speedFactor="0.9" speedDev="0"',
                                                      'speedFactor="0.9" speedDev="0.1"'))
    (tmp_path / "idm.rou.xml").write_text(text.replace('id="calm_yield"',
                                                       'id="calm_yield" carFollowModel="IDM"'))
    # every decel at most max accel + max sigma*accel: the yield band is not all braking
    (tmp_path / "decel.rou.xml").write_text(text.replace('decel="4.5"', 'decel="3.0"')
                                            .replace('decel="4.0"', 'decel="3.0"'))
    out = tmp_path / "out"
    proc = _cli("run", "--out", str(out), "--duration", "2", "--no-figures", *args)
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.stdout[-1000:], err[-2000:])
    assert "\n" not in err and "Traceback" not in err and err.startswith("error: "), err
    assert flag in err, err
    assert not out.exists()  # before any work


def test_library_errors_name_the_flag(nets):
    with pytest.raises(ConfigError, match="--ego-route"):
        scenario_from_network(nets["grid"], ego_edges=("B2B1", "B1B0", "B0B1"))  # B1B0 -> B0B1: a U-turn


def test_foes_and_types_from_the_users_route_file(nets, tmp_path):
    # the shipped types plus the user's routes: one crossing the ego's, one elsewhere (no zone),
    # and a flow that uses two of the types (the foes are drawn from those)
    text = ROUTE_FILE.read_text().split("<!-- The automated vehicle goes straight")[0]
    routes = tmp_path / "user.rou.xml"
    routes.write_text(text + """
    <route id="west_east" edges="A1B1 B1C1"/>
    <route id="far_away" edges="A0B0 B0C0"/>
    <flow id="f" route="west_east" type="calm_yield" begin="0" end="10" number="2"/>
    <vehicle id="v" route="far_away" type="ignore_foe" depart="0"/>
</routes>""")
    sc = scenario_from_network(nets["grid"], routes, ("B2B1", "B1B0"))
    assert [f.edges for f in sc.foes] == [("A1B1", "B1C1"), ("A0B0", "B0C0")]
    assert sc.foe_types == ("calm_yield", "ignore_foe")
    st = scenario_setup(sc.with_sumo_routes(nets["vtypes"]), 0.1)
    assert st.foe_routes == ("r_west_east",) and st.dropped == ("r_far_away",)
    # SUMO loads the types only: the user's flows and vehicles never enter unsupervised
    doc = vtype_document(routes)
    assert b"<flow" not in doc and b"<vehicle" not in doc and doc.count(b"<vType") == 5
