"""Candidates for bench/realism_search.py, fifth search (docs/sumo.md, "The search", fifth search): the
sublane model. The fourth search measured SUMO's per-lane time headways as half as irregular as I-80's
(cv 0.24 against 0.53) and ruled out the number of lane changes as the cause; what LC2013 cannot give is
a lane change into a gap that is not yet safe, or a vehicle that straddles two lanes while it moves over.
SL2015 (active when `--lateral-resolution` is set) moves vehicles sideways at a finite speed, lets them
occupy two lanes while they change, and has a lateral imperfection (lcSigma) and pushiness (lcPushy).

    python bench/realism_candidates5.py BATCH > batch.json
    cd bench && PYTHONPATH=.. python realism_search.py ../batch.json --seeds 0 --workers 2 --log realism_search_log.jsonl

BATCH: sublane, pushy, sigma, confirm (with --seeds 1,2), models (SUMO's other car-following models), kerner, idmneck,
spread_preset (with --seeds 0,...,9), spread_best (with --seeds 3,...,9).
"""

import json
import sys

from bench.realism_candidates4 import cand, idm_cand


def sublane(resolution: float = 0.8) -> list[str]:
    """SUMO options that switch lane changing to SL2015 at the given lateral resolution (m)."""
    return ["--lateral-resolution", str(resolution)]


def preset_sl(name: str, res: float = 0.8, car: dict | None = None, attrs: dict | None = None) -> dict:
    """The preset's 3 -> 2 lane plant with SL2015 drivers: ``car`` VehicleType fields, ``attrs`` SL2015's own
    parameters (written as vType attributes)."""
    return {"base": "sumo-ngsim", "name": name, "car": {"laneChangeModel": "SL2015", **(car or {})},
            "cf_params": dict(attrs or {}), "sumo_args": sublane(res)}


def four_sl(name: str, res: float = 0.8, car: dict | None = None, attrs: dict | None = None, cc1: float = 1.7) -> dict:
    """The fourth search's 4 -> 3 lane 1000 m plant (W99 cc1) with SL2015 drivers, as ``preset_sl``."""
    d = cand(name, cc1=cc1, length=1000.0, sumo_args=sublane(res))
    d["car"].update({"laneChangeModel": "SL2015", **(car or {})})
    d["cf_params"].update(attrs or {})
    return d


def other_model(name: str, model: str, sigma: float = 0.0, cf: dict | None = None, neck: float | None = None,
                demand: bool = False) -> dict:
    """The preset's plant driven by another SUMO car-following model (minGap 2.5 m, accel 2.6, decel 4.5
    m/s^2, tau 1 s, ``sigma``; ``cf`` its own parameters); neck: a speed limit (m/s) on the lane-drop edge;
    demand: mainline 2.0 -> 1.3 veh/s."""
    car = {"carFollowModel": model, "minGap": 2.5, "accel": 2.6, "decel": 4.5, "tau": 1.0, "sigma": sigma}
    d = {"base": "sumo-ngsim", "name": f"preset {name}", "car": car, "cf_params": dict(cf or {}), "cf_replace": True}
    if neck is not None:
        d["network"] = {"speed_bottleneck": neck}
    if demand:
        d["main_before"], d["main_after"] = 2.0, 1.3
    return d


def batch_sublane() -> list[dict]:
    """SL2015 on the preset's 3 -> 2 lane plant and on the fourth search's best 4 -> 3 lane plant (1000 m,
    cc1 1.7 s), with lateral imperfection, pushy and eager lane changers."""
    pre, four = preset_sl, four_sl
    sigma = {"lcSigma": 0.5}
    pushy = {"lcPushy": 0.5}  # SL2015's; with lcAssertive 2 (a VehicleType field)
    eager = {"lcSpeedGain": 10.0, "lcKeepRight": 0.0}
    return [pre("preset SL 0.8"), pre("preset SL 0.8 sigma .5", attrs=sigma),
            pre("preset SL 0.8 pushy", car={"lcAssertive": 2.0}, attrs=pushy),
            pre("preset SL 0.8 pushy eager", car={"lcAssertive": 2.0, **eager}, attrs=pushy), pre("preset SL 1.6", 1.6),
            four("4L1k cc1.7 SL 0.8"), four("4L1k cc1.7 SL 0.8 sigma .5", attrs=sigma),
            four("4L1k cc1.7 SL 0.8 pushy", car={"lcAssertive": 2.0}, attrs=pushy),
            four("4L1k cc1.7 SL 0.8 pushy eager", car={"lcAssertive": 2.0, **eager}, attrs=pushy),
            four("4L1k cc1.7 SL 1.6", 1.6)]


def batch_pushy() -> list[dict]:
    """Between SL2015's cooperative default and the pushy drivers of `sublane` (lcPushy 0.5 with lcAssertive 2
    gave I-80's flow spread, 1.0-1.7, but 3-8 x its slow share): lcPushy 0.1-0.3 at SUMO's lcAssertive."""
    out = [preset_sl(f"preset SL 0.8 lcPushy {p}", attrs={"lcPushy": p}) for p in (0.1, 0.2, 0.3)]
    out += [four_sl(f"4L1k cc1.7 SL 0.8 lcPushy {p}", attrs={"lcPushy": p}) for p in (0.1, 0.2)]
    out.append(preset_sl("preset SL 0.8 lcPushy 0.2 sigma .5", attrs={"lcPushy": 0.2, "lcSigma": 0.5}))
    return out


def four_sigma(sigma: float, cc1: float = 1.7) -> dict:
    """The 4 -> 3 lane 1000 m plant with SL2015 drivers of lateral imperfection lcSigma."""
    return four_sl(f"4L1k cc1.{round(10 * (cc1 - 1))} SL 0.8 sigma {sigma}", attrs={"lcSigma": sigma}, cc1=cc1)


def batch_sigma() -> list[dict]:
    """Around the best of `sublane` (4L1k cc1.7 SL 0.8 sigma .5: 7 of 8 in range on seed 0, flow cv 0.56)."""
    return [four_sigma(s) for s in (0.3, 0.8, 1.0)] + [four_sigma(0.5, cc1=1.6)]


def batch_confirm() -> list[dict]:
    """The best of `sublane` on other seeds (run with --seeds 1,2)."""
    return [{**four_sigma(0.5), "name": "4L1k cc1.7 SL 0.8 sigma .5"}]  # the name of its seed-0 run


def batch_models() -> list[dict]:
    """SUMO's car-following models not tried before, on the preset's plant (minGap 2.5 m, accel 2.6, decel
    4.5 m/s^2, tau 1 s; sigma 0.5 for the Krauss family, whose dawdling it sets): PWagner2009 (drivers act at
    random action points, meant to reproduce measured headway distributions), BKerner (Kerner's
    three-phase model: synchronized flow, a two-dimensional region of states in the flow-density plane),
    SmartSK, Daniel1, KraussPS, IDMM and ACC, each with SUMO's own defaults of its parameters."""
    m = other_model
    return [m("PWagner2009 s.5", "PWagner2009", 0.5), m("BKerner", "BKerner"), m("BKerner s.5", "BKerner", 0.5),
            m("SmartSK s.5", "SmartSK", 0.5), m("Daniel1 s.5", "Daniel1", 0.5), m("KraussPS s.5", "KraussPS", 0.5),
            m("IDMM", "IDMM"), m("ACC", "ACC")]


def batch_kerner() -> list[dict]:
    """BKerner and KraussPS free-flow through the preset's bottleneck (`models`: 4496 and 4165 veh/h pass the
    two lanes): a tighter bottleneck (a speed limit on the lane-drop edge, `speed_bottleneck`) or more demand
    (mainline 2.0 -> 1.3 veh/s), so that a queue stands on the segment; BKerner's k 0.5 (SUMO's default) or 1."""
    m = other_model
    return [m("BKerner main 1.3", "BKerner", demand=True), m("BKerner main 1.3 neck 15", "BKerner", neck=15.0, demand=True),
            m("BKerner neck 10", "BKerner", neck=10.0), m("BKerner k1 neck 10", "BKerner", cf={"k": 1.0}, neck=10.0),
            m("BKerner neck 6", "BKerner", neck=6.0), m("KraussPS s.5 neck 10", "KraussPS", 0.5, neck=10.0)]


def batch_idmneck() -> list[dict]:
    """IDM drivers with SUMO's perception errors (the driver-state device) gave irregular flows but no queue:
    SUMO inserts them at about 1000 veh/h per lane, which the bottleneck passes (fourth search, `driverstate`,
    `insertion`). Here the bottleneck is made tighter than the insertion: the preset's 3 -> 2 lanes with a
    speed limit on the lane-drop edge (8 or 10 m/s), or the 4-lane 1000 m plant dropping to 2 lanes."""
    out = []
    for neck in (8.0, 10.0):
        for w in (None, 0.8, 0.9):
            d = idm_cand(f"3L2k IDM aw {w} neck {neck:g}", awareness=w)
            d["network"] = {"speed_bottleneck": neck}  # the preset's 3 -> 2 lanes and 2000 m
            out.append(d)
    for w in (None, 0.8):
        d = idm_cand(f"4L1k->2 IDM aw {w}", awareness=w)
        d["network"]["bottleneck_lanes"] = 2
        out.append(d)
    return out


def batch_spread_preset() -> list[dict]:
    """The preset itself as a candidate, for the seed-to-seed spread of each statistic (run with --seeds 0,...,9)."""
    return [{"base": "sumo-ngsim", "name": "preset sumo-ngsim"}]


def batch_spread_best() -> list[dict]:
    """The two best other plants, for their seed-to-seed spread (run with --seeds 3,...,9; seeds 0-2 are in
    the log under the same names): the fourth search's 4L1k cc1 1.7 s and this search's sublane variant."""
    return [cand("4L L1000 cc1 1.7", cc1=1.7, length=1000.0), batch_confirm()[0]]


BATCHES = {"sublane": batch_sublane, "pushy": batch_pushy, "sigma": batch_sigma, "confirm": batch_confirm,
           "models": batch_models, "kerner": batch_kerner, "idmneck": batch_idmneck,
           "spread_preset": batch_spread_preset, "spread_best": batch_spread_best}

if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in BATCHES:
        print(f"usage: python bench/realism_candidates5.py {{{','.join(BATCHES)}}}", file=sys.stderr)
        sys.exit(2)
    json.dump(BATCHES[sys.argv[1]](), sys.stdout, indent=1)
