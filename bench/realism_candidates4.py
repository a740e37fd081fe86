"""Candidates for bench/realism_search.py, fourth search (docs/sumo.md, "The search", fourth search): a
4 -> 3 lane drop instead of 3 -> 2, so that the queue can carry I-80's flow per lane at I-80's jam
spacing and headway (the triangular fundamental diagram through I-80's state, density 43.7 veh/km/lane,
flow 1240 veh/h/lane, wave speed -21.3 km/h, has a headway of 1.66 s and a jam spacing of 9.8 m; two
lanes at that headway discharge about 3600 veh/h, less than the 3 x 1240 = 3720 veh/h the 3-lane queue
carries, whereas three lanes carry 4 x 1240 / 3 = 1650 veh/h/lane).

    python bench/realism_candidates4.py BATCH > batch.json
    cd bench && PYTHONPATH=.. python realism_search.py ../batch.json --seeds 0 --workers 2 --log realism_search_log.jsonl

BATCH: lanes4, length, hetero, errors, confirm, period, spread, driverstate, driverstate2, ballistic,
insertion, lanechange, wiedemann.

(confirm: with --seeds 1,2.) Every candidate of `cand` overrides sumo-ngsim: 4 lanes dropping to 3, mainline
2.0 -> 1.55 veh/s, ramp demand 0.1 veh/s, meter capacity 1.45 veh/s, open loop at 1.34 veh/s (the values
of the second search's 4-lane runs, log lines 215-220).
"""

import json
import sys


def cand(name: str, mg: float = 5.0, cc1: float = 1.5, c45: float = 0.7, cc2: float = 8.0, extra: dict | None = None,
         length: float | None = None, **kw) -> dict:
    """One W99 car type (minGap = cc0 = mg, cc1, cc4/cc5 = -/+c45, cc2) on the 4 -> 3 lane network;
    length: the segment length (m, default the preset's 2000)."""
    cf = {"cc0": mg, "cc1": cc1, "cc2": cc2, "cc4": -c45, "cc5": c45, "cc7": 0.25, "cc8": 4.5, "cc9": 2.0, **(extra or {})}
    d = {"base": "sumo-ngsim", "main_before": 2.0, "main_after": 1.55, "ramp": 0.1, "meter": {"capacity": 1.45},
         "q_out": 1.34, "name": name, "car": {"accel": 4.5, "minGap": mg, "carFollowModel": "W99"}, "cf_params": cf,
         "cf_replace": True, "network": {"lanes": 4, "bottleneck_lanes": 3}}
    if length is not None:
        d["network"]["segment_length"] = length
    d.update(kw)
    return d


def batch_lanes4() -> list[dict]:
    """Around the second search's best 4-lane run (minGap 5 m, cc1 1.5 s, cc4/cc5 -+0.7), on 2000 m."""
    out = [cand("4L 217 repeat")]
    out += [cand(f"4L c45 {c}", c45=c) for c in (0.6, 0.8, 0.9)]
    out += [cand(f"4L cc1 {t}", cc1=t) for t in (1.4, 1.6, 1.7)]
    out += [cand(f"4L mg {m}", mg=m) for m in (4.0, 4.5, 5.5)]
    out += [cand(f"4L cc2 {c}", cc2=c) for c in (6.0, 10.0)]
    out += [cand("4L cc1 1.6 c45 0.8", cc1=1.6, c45=0.8), cand("4L cc1 1.6 mg4.5 c45 .8", cc1=1.6, mg=4.5, c45=0.8)]
    return out


def batch_length() -> list[dict]:
    """The same drivers on 1000, 1250 and 1500 m segments (on 2000 m the speed std was 1.8-2.4 x I-80's)."""
    kws = (("217", {}), ("cc1 1.7", {"cc1": 1.7}), ("mg5.5", {"mg": 5.5}), ("cc1 1.6 c45 .8", {"cc1": 1.6, "c45": 0.8}))
    return [cand(f"4L L{L:.0f} {nm}", length=L, **kw) for L in (1000.0, 1250.0, 1500.0) for nm, kw in kws]


def _variants(d: dict, vs: list[dict]) -> dict:
    d["variants"] = vs
    return d


def batch_hetero() -> list[dict]:
    """The flow spread (0.5-0.7 of I-80's): trucks, two-type W99 mixes, an IDM minority, on 1000 m."""
    out = [cand(f"4L1k cc1.7 trucks {ts}", cc1=1.7, length=1000.0, truck_share=ts) for ts in (0.05, 0.1)]
    out.append(_variants(cand("4L1k mix 1.4/4 + 2.0/6", cc1=1.4, mg=4.0, length=1000.0),
                         [{"id": "car1", "share": 0.5, "car": {"minGap": 6.0}, "cf_params": {"cc0": 6.0, "cc1": 2.0}}]))
    out.append(_variants(cand("4L1k mix 1.5/4.5 + 1.9/5.5", cc1=1.5, mg=4.5, length=1000.0),
                         [{"id": "car1", "share": 0.5, "car": {"minGap": 5.5}, "cf_params": {"cc0": 5.5, "cc1": 1.9}}]))
    idm = {"id": "car1", "car": {"carFollowModel": "IDM", "accel": 3.0, "decel": 2.0, "tau": 0.6, "minGap": 2.0},
           "cf_params": {"delta": 4.0}, "cf_replace": True}
    out += [_variants(cand(f"4L1k cc1.7 + {sh} IDM a3 T.6", cc1=1.7, length=1000.0), [{**idm, "share": sh}])
            for sh in (0.2, 0.3)]
    out.append(cand("4L1.5k cc1.6 c45.8 trucks 0.05", cc1=1.6, c45=0.8, length=1500.0, truck_share=0.05))
    out.append(cand("4L1k cc1.8", cc1=1.8, length=1000.0))
    out.append(cand("4L1k cc1.7 mg4.5", cc1=1.7, mg=4.5, length=1000.0))
    d = cand("4L1k cc1.7 speedFactor sd .2", cc1=1.7, length=1000.0)
    d["car"]["speedFactor"] = "normc(1,0.2,0.6,1.4)"
    out.append(d)
    return out


def spread_types(name: str, types: list[tuple[float, float, dict]], length: float = 1000.0, **kw) -> dict:
    """Equal shares of W99 drivers, types = [(cc1, minGap, extra cf_params)]: the first is the car, the
    others variants."""
    (t0, m0, x0), rest = types[0], types[1:]
    share = 1.0 / len(types)
    return _variants(cand(name, cc1=t0, mg=m0, length=length, extra=dict(x0), **kw),
                     [{"id": f"car{i}", "share": share, "car": {"minGap": m}, "cf_params": {"cc0": m, "cc1": t, **x}}
                      for i, (t, m, x) in enumerate(rest, 1)])


def batch_errors() -> list[dict]:
    """Five-type W99 spreads, EIDM drivers with estimation and driving errors, lane-change eagerness."""
    out = [spread_types("4L1k spread5", [(1.1, 3.0, {}), (1.4, 4.0, {}), (1.7, 5.0, {}), (2.0, 6.0, {}), (2.3, 7.0, {})]),
           spread_types("4L1k spread5 cc1 only",
                        [(1.2, 5.0, {}), (1.45, 5.0, {}), (1.7, 5.0, {}), (1.95, 5.0, {}), (2.2, 5.0, {})])]
    eidm = {"carFollowModel": "EIDM", "accel": 2.0, "decel": 2.5, "tau": 1.2, "minGap": 2.5}
    err = {"sigmaerror": 0.1, "sigmagap": 0.1, "sigmaleader": 0.02, "treaction": 0.5, "tPersEstimate": 10.0,
           "tPersDrive": 3.0}
    out += [_variants(cand(f"4L1k cc1.7 + {nm}% EIDM err", cc1=1.7, length=1000.0),
                      [{"id": "car1", "share": sh, "car": eidm, "cf_params": err, "cf_replace": True}])
            for sh, nm in ((0.3, "30"), (0.5, "50"))]
    d = cand("4L1k cc1.7 lcSpeedGain 3.0", cc1=1.7, length=1000.0)
    d["car"]["lcSpeedGain"] = 3.0
    out.append(d)
    d = cand("4L1k cc1.7 lcAssertive 3 lcSG 2", cc1=1.7, length=1000.0)
    d["car"].update(lcSpeedGain=2.0, lcAssertive=3.0)
    out.append(d)
    return out


def batch_confirm() -> list[dict]:
    """The best three of seed 0, for seeds 1 and 2."""
    names = ("4L1.5k cc1.6 c45.8 trucks 0.05", "4L1k cc1.8")
    picked = [d for d in batch_hetero() if d["name"] in names]
    return picked + [d for d in batch_length() if d["name"] == "4L L1000 cc1 1.7"]


def batch_period() -> list[dict]:
    """Longer periods (0.5-0.7 of I-80's on 1000 m; the waves coarsen as they travel) without the 2000 m
    segment's amplitude: 1250-1500 m with longer headways, softer oscillation (cc4/cc5 -+0.8) or trucks."""
    out = [cand(f"4L1.5k cc1 {t} c45.8", cc1=t, c45=0.8, length=1500.0) for t in (1.7, 1.8)]
    out += [cand(f"4L1.5k cc1 {t} c45.8 trucks .05", cc1=t, c45=0.8, length=1500.0, truck_share=0.05) for t in (1.7, 1.8)]
    out += [cand(f"4L1.25k cc1 {t}", cc1=t, length=1250.0) for t in (1.8, 1.9)]
    out += [cand("4L1.5k cc1 1.8", cc1=1.8, length=1500.0), cand("4L1.5k cc1 1.9 c45.8", cc1=1.9, c45=0.8, length=1500.0)]
    return out


def batch_spread() -> list[dict]:
    """Irregular headways (SUMO's per-lane headway cv 0.24 against I-80's 0.53, bench/realism_headways.py):
    ten driver types spanning a wide range of cc1 (and of minGap or cc2) around cc1 1.7 s / minGap 5 m."""
    lin = [round(1.0 + 1.4 * k / 9, 3) for k in range(10)]  # 1.0 .. 2.4 s, mean 1.7
    wide = [round(0.8 + 1.8 * k / 9, 3) for k in range(10)]  # 0.8 .. 2.6 s
    mgs = [round(3.0 + 4.0 * k / 9, 3) for k in range(10)]  # 3 .. 7 m
    cc2s = [round(4.0 + 8.0 * k / 9, 3) for k in range(10)]  # 4 .. 12 m
    return [spread_types("4L1k cc1 1.0-2.4", [(t, 5.0, {}) for t in lin]),
            spread_types("4L1k cc1 0.8-2.6", [(t, 5.0, {}) for t in wide]),
            spread_types("4L1k cc1 1.0-2.4 mg 3-7", [(t, m, {}) for t, m in zip(lin, mgs)]),
            spread_types("4L1k cc1 1.0-2.4 mg 7-3", [(t, m, {}) for t, m in zip(lin, mgs[::-1])]),
            spread_types("4L1k cc2 4-12", [(1.7, 5.0, {"cc2": c}) for c in cc2s]),
            spread_types("4L1.5k cc1 1.0-2.4 c45.8", [(t, 5.0, {}) for t in lin], length=1500.0, c45=0.8),
            spread_types("4L1k cc1 skewed", [(t, 5.0, {}) for t in (1.2, 1.4, 1.6, 2.0, 2.8)]),
            spread_types("4L1k cc1 1.0-2.4 trucks .05", [(t, 5.0, {}) for t in lin], truck_share=0.05)]


def driverstate_args(awareness: float) -> list[str]:
    """SUMO options giving every vehicle the driver-state device at this (constant) awareness."""
    return ["--device.driverstate.probability", "1", "--device.driverstate.initialAwareness", f"{awareness:g}",
            "--device.driverstate.minAwareness", f"{min(awareness, 0.1):g}"]


def idm_cand(name: str, a: float = 1.5, b: float = 2.0, T: float = 1.5, mg: float = 3.0, awareness: float | None = None,
             length: float = 1000.0, model: str = "IDM", **kw) -> dict:
    """IDM (or Krauss) drivers on the 4 -> 3 lane network, with SUMO's driver-state device (perception errors
    of gap and speed difference, an Ornstein-Uhlenbeck error whose noise grows as the awareness falls;
    IDM and Krauss apply it, W99 does not) on every vehicle when awareness is given."""
    d = cand(name, length=length, **kw)
    d["car"] = {"carFollowModel": model, "accel": a, "decel": b, "tau": T, "minGap": mg}
    d["cf_params"] = {"delta": 4.0} if model == "IDM" else {}
    if awareness is not None:
        d["sumo_args"] = driverstate_args(awareness)
    return d


def batch_driverstate() -> list[dict]:
    """Irregular headways from perception errors instead of W99's deterministic gap band."""
    out = [idm_cand("4L1k IDM", awareness=None)]
    out += [idm_cand(f"4L1k IDM aw {w}", awareness=w) for w in (0.5, 0.7, 0.9)]
    out += [idm_cand(f"4L1k IDM T1.3 aw {w}", T=1.3, awareness=w) for w in (0.5, 0.7)]
    out += [idm_cand(f"4L2k IDM aw {w}", awareness=w, length=2000.0) for w in (0.5, 0.7)]
    out += [idm_cand(f"4L1k Krauss aw {w}", a=2.6, b=4.5, T=1.5, mg=3.0, awareness=w, model="Krauss") for w in (0.5,)]
    return out


def batch_driverstate2() -> list[dict]:
    """IDM drivers alone do not queue (insertion passes no more than the bottleneck does): a minority of
    IDM drivers with perception errors among the W99 drivers of 4L1k cc1 1.7 s (W99 ignores the device)."""
    out = []
    for share in (0.3, 0.5):
        for w in (0.5, 0.7):
            d = cand(f"4L1k cc1.7 + {share} IDM aw {w}", cc1=1.7, length=1000.0)
            d["variants"] = [{"id": "car1", "share": share, "car": {"carFollowModel": "IDM", "accel": 1.5, "decel": 2.0,
                                                                      "tau": 1.5, "minGap": 3.0},
                              "cf_params": {"delta": 4.0}, "cf_replace": True}]
            d["sumo_args"] = driverstate_args(w)
            out.append(d)
    return out


def batch_ballistic() -> list[dict]:
    """SUMO's ballistic position update (--step-method.ballistic) instead of Euler, on the preset's plant
    and on 4L1k cc1.7 s, with and without a 1 s action step."""
    bal = ["--step-method.ballistic", "true"]
    out = [{"base": "sumo-ngsim", "name": "preset ballistic", "sumo_args": bal},
           {"base": "sumo-ngsim", "name": "preset ballistic asl 1", "sumo_args": bal, "car": {"actionStepLength": 1.0}}]
    d = cand("4L1k cc1.7 ballistic", cc1=1.7, length=1000.0, sumo_args=bal)
    out.append(d)
    d = cand("4L1k cc1.7 ballistic asl 1", cc1=1.7, length=1000.0, sumo_args=bal)
    d["car"]["actionStepLength"] = 1.0
    out.append(d)
    return out


def batch_insertion() -> list[dict]:
    """IDM drivers with perception errors queued nowhere because the insertion passed only about 1000
    veh/h/lane: insertion at the largest safe speed (depart_speed "max") instead of the desired speed."""
    out = [idm_cand(f"4L1k IDM aw {w} depart max", awareness=w, depart_speed="max") for w in (None, 0.7, 0.9)]
    out += [idm_cand(f"4L1k IDM T1.2 aw {w} depart max", T=1.2, awareness=w, depart_speed="max") for w in (0.7,)]
    out += [idm_cand(f"3L2k IDM T1.2 aw {w} depart max", T=1.2, awareness=w, depart_speed="max") for w in (0.7,)]
    out[-1]["network"] = {}  # the preset's 3 -> 2 lanes and 2000 m (with the 4-lane demand and meter)
    return out


def batch_lanechange() -> list[dict]:
    """Lane changes: I-80 has 0.60 per vehicle-km in the window, the preset 0.21 (bench/realism_headways.py).
    Eager LC2013 drivers on the preset's plant (3 lanes, not `cand`): speed gain, no keep-right urge, and
    overtaking on the right (US freeways allow it; LC2013 forbids it by default, lcOvertakeRight = 0)."""
    def pre(name, car=None, attrs=None):
        d = {"base": "sumo-ngsim", "name": name, "car": dict(car or {})}
        if attrs:
            d["cf_params"] = dict(attrs)  # written as vType attributes beside the W99 parameters
        return d
    return [pre("preset lcSG 5 kr 0", {"lcSpeedGain": 5.0, "lcKeepRight": 0.0}),
            pre("preset lcSG 10 kr 0", {"lcSpeedGain": 10.0, "lcKeepRight": 0.0}),
            pre("preset lcSG 5 kr 0 coop .3 ass 2", {"lcSpeedGain": 5.0, "lcKeepRight": 0.0, "lcCooperative": 0.3,
                                                      "lcAssertive": 2.0}),
            pre("preset lcSG 20 kr 0 lookahead 0", {"lcSpeedGain": 20.0, "lcKeepRight": 0.0}, {"lcSpeedGainLookahead": 0.0}),
            pre("preset overtake right", None, {"lcOvertakeRight": 1.0}),
            pre("preset overtake right lcSG 3 kr 0", {"lcSpeedGain": 3.0, "lcKeepRight": 0.0}, {"lcOvertakeRight": 1.0}),
            pre("preset overtake right lcSG 10 kr 0", {"lcSpeedGain": 10.0, "lcKeepRight": 0.0}, {"lcOvertakeRight": 1.0})]


def batch_wiedemann() -> list[dict]:
    """SUMO's Wiedemann 74 model (carFollowModel "Wiedemann": psycho-physical thresholds with random
    perception, parameters security and estimation) instead of W99, on the preset's 3-lane plant and on
    the 4-lane 1000 m network (minGap 2.5 m; SUMO's defaults security 0.5, estimation 0.5)."""
    def w74(name, security, estimation, lanes4=False, mg=2.5):
        car = {"carFollowModel": "Wiedemann", "minGap": mg, "accel": 2.6, "decel": 4.5}
        cf = {"security": security, "estimation": estimation}
        if lanes4:
            d = cand(name, length=1000.0)
            d["car"], d["cf_params"] = car, cf
            return d
        return {"base": "sumo-ngsim", "name": name, "car": car, "cf_params": cf, "cf_replace": True}
    out = [w74(f"preset W74 sec {a} est {b}", a, b) for a, b in ((0.5, 0.5), (1.0, 0.5), (0.5, 1.0), (1.0, 1.0))]
    out += [w74(f"4L1k W74 sec {a} est {b}", a, b, lanes4=True) for a, b in ((0.5, 0.5), (1.0, 1.0))]
    return out


BATCHES = {"lanes4": batch_lanes4, "length": batch_length, "hetero": batch_hetero, "errors": batch_errors,
           "confirm": batch_confirm, "period": batch_period,
           "spread": batch_spread, "driverstate": batch_driverstate,
           "driverstate2": batch_driverstate2, "ballistic": batch_ballistic,
           "insertion": batch_insertion, "lanechange": batch_lanechange,
           "wiedemann": batch_wiedemann}

if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in BATCHES:
        print(f"usage: python bench/realism_candidates4.py {{{','.join(BATCHES)}}}", file=sys.stderr)
        sys.exit(2)
    json.dump(BATCHES[sys.argv[1]](), sys.stdout, indent=1)
