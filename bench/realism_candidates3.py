"""Candidates for bench/realism_search.py, third search (docs/sumo.md, "The search", third search): overrides
of the sumo-ngsim preset (its meter, demand and open-loop rate r = 0.09 veh/s) with a heterogeneous car
population (``VehicleMix.variants``), trucks, the bottleneck geometry.

    python bench/realism_candidates3.py BATCH > batch.json      # BATCH: mix, trucks, geometry, ...
    cd bench && PYTHONPATH=.. python realism_search.py ../batch.json --seeds 0 --workers 1 --log realism_search_log.jsonl
"""

import json
import sys

BASE_CF = {"cc0": 6.0, "cc1": 1.4, "cc2": 8.0, "cc4": -1.0, "cc5": 1.0, "cc7": 0.25, "cc8": 4.5, "cc9": 2.0}


def cand(name: str, types: list[tuple[float, float, float, dict]], **kw) -> dict:
    """types: [(share, cc1, minGap (= cc0), extra cf_params)]; the first is the preset's 'car', the others variants."""
    (s0, cc1, mg, extra), rest = types[0], types[1:]
    c = {"base": "sumo-ngsim", "name": name, "car": {"minGap": mg, **extra.pop("car", {}), **kw.pop("car", {})},
         "cf_params": {**BASE_CF, "cc0": mg, "cc1": cc1, **extra}, "cf_replace": True}
    if rest:
        c["variants"] = [{"id": f"car{i + 1}", "share": s, "car": {"minGap": m, **x.pop("car", {})},
                          "cf_params": {"cc0": m, "cc1": t, **x}} for i, (s, t, m, x) in enumerate(rest)]
    c.update(kw)
    return c


def half(name, a, b, **kw):
    """Two equal halves: a = (cc1, minGap), b = (cc1, minGap)."""
    return cand(name, [(0.5, a[0], a[1], {}), (0.5, b[0], b[1], {})], **kw)


def batch_mix() -> list[dict]:
    out = [
        half("mix 1.1/4 1.8/6", (1.1, 4.0), (1.8, 6.0)),
        half("mix 1.1/4 1.7/8", (1.1, 4.0), (1.7, 8.0)),
        half("mix 1.2/5 1.6/7", (1.2, 5.0), (1.6, 7.0)),
        half("mix cc1 1.1 1.7 mg6", (1.1, 6.0), (1.7, 6.0)),
        half("mix mg 4 8 cc1 1.4", (1.4, 4.0), (1.4, 8.0)),
        half("mix 1.1/8 1.7/4", (1.1, 8.0), (1.7, 4.0)),
        cand("mix3 1.0/4 1.4/6 1.8/8", [(1 / 3, 1.0, 4.0, {}), (1 / 3, 1.4, 6.0, {}), (1 / 3, 1.8, 8.0, {})]),
        cand("mix 80% 1.25/5.5 20% 2.0/8", [(0.8, 1.25, 5.5, {}), (0.2, 2.0, 8.0, {})]),
        cand("mix cc2 6/10", [(0.5, 1.4, 6.0, {"cc2": 6.0}), (0.5, 1.4, 6.0, {"cc2": 10.0})]),
        cand("mix 1.1/4 cc2 6, 1.7/8 cc2 10", [(0.5, 1.1, 4.0, {"cc2": 6.0}), (0.5, 1.7, 8.0, {"cc2": 10.0})]),
    ]
    return out


def one(name, cc1=1.4, mg=6.0, extra=None, **kw):
    return cand(name, [(1.0, cc1, mg, extra or {})], **kw)


def batch_react() -> list[dict]:
    """Reaction delays: the action step (decisions every 1-2 s instead of every 0.5 s step) and the
    startup delay after a stop (the time shift between successive vehicles, Newell's tau)."""
    out = [one(f"asl {a:g}", car={"actionStepLength": a}) for a in (1.0, 1.5, 2.0)]
    out += [one(f"startup {d:g}", car={"startupDelay": d}) for d in (0.5, 1.0, 2.0)]
    out += [one("asl 1 mg5", mg=5.0, car={"actionStepLength": 1.0}),
            one("asl 1 mg5 cc1 1.2", cc1=1.2, mg=5.0, car={"actionStepLength": 1.0}),
            one("asl 1.5 mg5 cc1 1.2", cc1=1.2, mg=5.0, car={"actionStepLength": 1.5}),
            one("asl 1 cc1 1.2", cc1=1.2, car={"actionStepLength": 1.0})]
    return out


def batch_react2() -> list[dict]:
    """The action step slows the waves (1.5 s: wave speed 1.2) but deepens them: damp the oscillation
    (cc2, cc4/cc5) and mix reaction times."""
    out = []
    for a in (1.0, 1.5):
        for cc2 in (4.0, 6.0):
            out.append(one(f"asl {a:g} cc2 {cc2:g}", extra={"cc2": cc2}, car={"actionStepLength": a}))
    for a, c45 in ((1.5, 1.2), (1.5, 1.5), (1.0, 1.2)):
        out.append(one(f"asl {a:g} cc45 {c45:g}", extra={"cc4": -c45, "cc5": c45}, car={"actionStepLength": a}))
    out.append(one("asl 1.5 cc2 6 cc45 1.2", extra={"cc2": 6.0, "cc4": -1.2, "cc5": 1.2}, car={"actionStepLength": 1.5}))
    out.append(cand("mix asl 1.5 / 0.5", [(0.5, 1.4, 6.0, {"car": {"actionStepLength": 1.5}}), (0.5, 1.4, 6.0, {"car": {"actionStepLength": 0.5}})]))
    out.append(cand("mix asl 2 / 0.5 cc2 6", [(0.5, 1.4, 6.0, {"cc2": 6.0, "car": {"actionStepLength": 2.0}}), (0.5, 1.4, 6.0, {"cc2": 6.0, "car": {"actionStepLength": 0.5}})]))
    return out


def batch_geom() -> list[dict]:
    """The bottleneck: where the lane drop is, how long the acceleration lane is, or no lane drop at all
    (3 -> 3: the on-ramp merge is the bottleneck, so a longer cc1 keeps the discharge; more demand)."""
    out = [one(f"pre_drop {d:g}", network={"pre_drop_length": d}) for d in (50.0, 600.0)]
    out.append(one("accel 500", network={"accel_length": 500.0}))
    nodrop = {"network": {"bottleneck_lanes": 3}, "main_before": 1.9, "main_after": 1.5}
    for cc1, mg in ((1.4, 6.0), (1.8, 6.0), (2.2, 6.0), (1.8, 4.0), (2.2, 4.0)):
        out.append(one(f"nodrop cc1 {cc1:g} mg{mg:g}", cc1=cc1, mg=mg, **json.loads(json.dumps(nodrop))))
    out.append(one("nodrop cc1 1.8 asl 1", cc1=1.8, car={"actionStepLength": 1.0}, **json.loads(json.dumps(nodrop))))
    return out


def batch_react3() -> list[dict]:
    """The action step with a shorter headway cc1, so that the effective time gap (about cc1 + the
    action step) and hence the discharge stay those of the preset."""
    out = []
    for a, cc1s in ((1.0, (0.8, 1.0, 1.2)), (1.5, (0.6, 0.8, 1.0))):
        for cc1 in cc1s:
            out.append(one(f"asl {a:g} cc1 {cc1:g}", cc1=cc1, car={"actionStepLength": a}))
    out.append(one("asl 1.5 cc1 0.8 mg 5", cc1=0.8, mg=5.0, car={"actionStepLength": 1.5}))
    out.append(one("asl 1.5 cc1 0.8 mg 7", cc1=0.8, mg=7.0, car={"actionStepLength": 1.5}))
    out.append(one("asl 1.5 cc1 0.8 pre600", cc1=0.8, car={"actionStepLength": 1.5}, network={"pre_drop_length": 600.0}))
    return out


def batch_cc6() -> list[dict]:
    """W99's cc6 (speed dependency of the oscillation, SUMO default 11.44): on the 1000 m segment cc6 = 0
    gave wave speed 1.19 (first search); untried on the 2000 m preset."""
    out = [one(f"cc6 {v:g}", extra={"cc6": v}) for v in (0.0, 3.0, 6.0)]
    out += [one(f"cc6 0 cc2 {c:g}", extra={"cc6": 0.0, "cc2": c}) for c in (6.0, 7.0)]
    out += [one("cc6 0 cc3 -15", extra={"cc6": 0.0, "cc3": -15.0}),
            one("cc6 0 cc1 1.3 mg5", cc1=1.3, mg=5.0, extra={"cc6": 0.0}),
            cand("cc6 0 mix 1.2/5 1.6/7", [(0.5, 1.2, 5.0, {"cc6": 0.0}), (0.5, 1.6, 7.0, {"cc6": 0.0})])]
    return out


def batch_cc6b() -> list[dict]:
    """cc6 between 0 and 6, and what might lengthen the period / shallow the waves at cc6 0-3:
    a slower oscillation (cc7), cc4/cc5, cc2."""
    out = [one(f"cc6 {v:g}", extra={"cc6": v}) for v in (2.0, 4.0, 5.0)]
    out += [one(f"cc6 {v:g} cc7 {c:g}", extra={"cc6": v, "cc7": c}) for v in (0.0, 3.0) for c in (0.1, 0.15)]
    out += [one(f"cc6 3 cc2 {c:g}", extra={"cc6": 3.0, "cc2": c}) for c in (7.0, 9.0)]
    out += [one("cc6 0 cc45 1.2", extra={"cc6": 0.0, "cc4": -1.2, "cc5": 1.2}),
            one("cc6 3 cc45 1.2", extra={"cc6": 3.0, "cc4": -1.2, "cc5": 1.2}),
            cand("cc6 3 mix 1.1/4 1.7/8", [(0.5, 1.1, 4.0, {"cc6": 3.0}), (0.5, 1.7, 8.0, {"cc6": 3.0})])]
    return out


def batch_speedneck() -> list[dict]:
    """No lane drop; the bottleneck is a speed limit on ``down`` (NetworkParams.speed_bottleneck): its
    capacity, about 3 / (cc1 + s_jam / limit), no longer needs a short headway, so I-80's triangular
    state (cc1 about 1.7 s, s_jam about 10 m: w = 21 km/h) can carry I-80's flow."""
    out = []
    for cc1, mg in ((1.4, 6.0), (1.7, 5.0), (1.7, 6.0)):
        for vl in (8.0, 11.0):
            out.append(one(f"vneck {vl:g} cc1 {cc1:g} mg{mg:g}", cc1=cc1, mg=mg, main_before=1.9, main_after=1.5,
                           network={"bottleneck_lanes": 3, "speed_bottleneck": vl}))
    out.append(one("drop vdown 36 cc1 1.7 mg5", cc1=1.7, mg=5.0, network={"speed_bottleneck": 36.0}))
    return out


def batch_speedneck2() -> list[dict]:
    """The speed-limit bottleneck with a longer headway (wave speed s_jam / cc1: 11 m / 1.9 s = 21 km/h)
    and a higher limit (capacity about 3 v / (s_jam + cc1 v + cc2 / 2)), with and without cc6 3."""
    out = []
    for cc1, mg, vl, cc6 in ((1.7, 6.0, 14.0, None), (1.9, 6.0, 16.7, None), (1.9, 6.0, 20.0, None),
                             (1.9, 5.0, 16.7, None), (2.2, 5.0, 20.0, None), (1.4, 6.0, 14.0, 3.0),
                             (1.7, 6.0, 16.7, 3.0), (1.4, 6.0, 13.0, None)):
        extra = {} if cc6 is None else {"cc6": cc6}
        out.append(one(f"vneck {vl:g} cc1 {cc1:g} mg{mg:g}" + ("" if cc6 is None else f" cc6 {cc6:g}"), cc1=cc1,
                       mg=mg, extra=extra, main_before=1.9, main_after=1.5,
                       network={"bottleneck_lanes": 3, "speed_bottleneck": vl}))
    return out


def batch_speedneck3() -> list[dict]:
    """The speed-limit bottleneck (slow share 0.7-0.9, std about 1 at 11 m/s) with what slows the waves and
    raises the flow spread on the lane-drop plant (cc6 0-3, the action step 1 s)."""
    out = []
    nk = dict(main_before=1.9, main_after=1.5)
    for vl in (11.0, 12.5):
        for cc6 in (0.0, 2.0):
            out.append(one(f"vneck {vl:g} cc6 {cc6:g}", extra={"cc6": cc6}, **nk,
                           network={"bottleneck_lanes": 3, "speed_bottleneck": vl}))
    out.append(one("vneck 11 asl 1", car={"actionStepLength": 1.0}, **nk,
                   network={"bottleneck_lanes": 3, "speed_bottleneck": 11.0}))
    out.append(one("vneck 12.5 asl 1", car={"actionStepLength": 1.0}, **nk,
                   network={"bottleneck_lanes": 3, "speed_bottleneck": 12.5}))
    out.append(one("vneck 11 cc6 0 cc2 9", extra={"cc6": 0.0, "cc2": 9.0}, **nk,
                   network={"bottleneck_lanes": 3, "speed_bottleneck": 11.0}))
    out.append(cand("vneck 11 cc6 0 mix 1.1/4 1.7/8", [(0.5, 1.1, 4.0, {"cc6": 0.0}), (0.5, 1.7, 8.0, {"cc6": 0.0})],
                    **nk, network={"bottleneck_lanes": 3, "speed_bottleneck": 11.0}))
    return out


def vneck(name, vl=12.5, cc1=1.4, mg=6.0, extra=None, network=None, **kw):
    return one(name, cc1=cc1, mg=mg, extra=extra, main_before=1.9, main_after=1.5,
               network={"bottleneck_lanes": 3, "speed_bottleneck": vl, **(network or {})}, **kw)


def batch_speedneck4() -> list[dict]:
    """Around 'vneck 12.5 cc6 0' (J 0.82: period 0.44, wave 1.36, flow cv 0.63 out): what lengthens the period."""
    out = [vneck("vn12.5 cc6 0 seg3000", extra={"cc6": 0.0}, network={"segment_length": 3000.0}),
           vneck("vn12.5 cc6 1", extra={"cc6": 1.0}),
           vneck("vn12 cc6 0", vl=12.0, extra={"cc6": 0.0}),
           vneck("vn13 cc6 0", vl=13.0, extra={"cc6": 0.0}),
           vneck("vn12.5 cc6 0 cc2 9", extra={"cc6": 0.0, "cc2": 9.0}),
           vneck("vn12.5 cc6 0 cc2 7", extra={"cc6": 0.0, "cc2": 7.0}),
           vneck("vn12.5 cc6 0 asl 1", extra={"cc6": 0.0}, car={"actionStepLength": 1.0}),
           vneck("vn12.5 cc6 0 cc45 0.8", extra={"cc6": 0.0, "cc4": -0.8, "cc5": 0.8}),
           vneck("vn12.5 cc6 0 cc1 1.6", cc1=1.6, extra={"cc6": 0.0}),
           vneck("vn12.5 cc6 0 trucks 0.08", extra={"cc6": 0.0}, truck_share=0.08),
           cand("vn12.5 cc6 0 mix 1.1/4 1.7/8", [(0.5, 1.1, 4.0, {"cc6": 0.0}), (0.5, 1.7, 8.0, {"cc6": 0.0})],
                main_before=1.9, main_after=1.5, network={"bottleneck_lanes": 3, "speed_bottleneck": 12.5})]
    return out


def batch_speedneck5() -> list[dict]:
    """The 3000 m segment (period 0.81 against 0.44 at 2000 m) with what damps the amplitude (cc2 7,
    cc1 1.6) and raises the flow spread (cc4/cc5 0.8, the mix, trucks)."""
    S = {"segment_length": 3000.0}
    out = [vneck("vn12.5 cc6 0 seg3k cc2 7", extra={"cc6": 0.0, "cc2": 7.0}, network=S),
           vneck("vn12.5 cc6 0 seg3k cc1 1.6", cc1=1.6, extra={"cc6": 0.0}, network=S),
           vneck("vn12.5 cc6 0 seg3k cc2 6", extra={"cc6": 0.0, "cc2": 6.0}, network=S),
           vneck("vn12.5 cc6 0 seg3k cc1 1.6 cc45 .8", cc1=1.6, extra={"cc6": 0.0, "cc4": -0.8, "cc5": 0.8}, network=S),
           vneck("vn13 cc6 0 seg3k cc2 7", vl=13.0, extra={"cc6": 0.0, "cc2": 7.0}, network=S),
           vneck("vn12.5 cc6 2 seg3k", extra={"cc6": 2.0}, network=S),
           cand("vn12.5 cc6 0 seg3k mix 1.2/5 1.6/7 cc2 7", [(0.5, 1.2, 5.0, {"cc6": 0.0, "cc2": 7.0}),
                                                           (0.5, 1.6, 7.0, {"cc6": 0.0, "cc2": 7.0})],
                main_before=1.9, main_after=1.5, network={"bottleneck_lanes": 3, "speed_bottleneck": 12.5, **S}),
           vneck("vn12.5 cc6 0 seg3k cc2 7 trucks .05", extra={"cc6": 0.0, "cc2": 7.0}, truck_share=0.05, network=S)]
    return out


def batch_cc6c() -> list[dict]:
    """The lane-drop plant with cc6 0 (6 of 8 within range: slow share 2.9 and period 0.26 out): a looser
    queue (longer standstill gap, shorter cc1), the 3000 m segment, cc6 1 with cc2 7."""
    out = [one(f"cc6 0 cc1 {c:g} mg{m:g}", cc1=c, mg=m, extra={"cc6": 0.0}) for c, m in ((1.2, 7.0), (1.2, 8.0), (1.0, 8.0))]
    out += [one("cc6 0 seg3k", extra={"cc6": 0.0}, network={"segment_length": 3000.0}),
            one("cc6 1 cc2 7", extra={"cc6": 1.0, "cc2": 7.0})]
    return out


def batch_cc6d() -> list[dict]:
    """Around 'cc6 0 cc1 1 mg8' (J 0.63: a looser queue, slow share 1.37, wave 1.87)."""
    out = [one("cc6 0 cc1 1 mg8 cc45 1.2", cc1=1.0, mg=8.0, extra={"cc6": 0.0, "cc4": -1.2, "cc5": 1.2}),
           one("cc6 0 cc1 0.9 mg9", cc1=0.9, mg=9.0, extra={"cc6": 0.0}),
           one("cc6 0 cc1 1 mg8 seg3k", cc1=1.0, mg=8.0, extra={"cc6": 0.0}, network={"segment_length": 3000.0}),
           one("cc6 2 cc1 1 mg8", cc1=1.0, mg=8.0, extra={"cc6": 2.0}),
           one("cc6 0 cc1 1.1 mg8", cc1=1.1, mg=8.0, extra={"cc6": 0.0}),
           one("cc6 0 cc1 1 mg8 cc2 9", cc1=1.0, mg=8.0, extra={"cc6": 0.0, "cc2": 9.0}),
           cand("vn12.5 cc6 0 mix 1.3/5 1.9/7", [(0.5, 1.3, 5.0, {"cc6": 0.0}), (0.5, 1.9, 7.0, {"cc6": 0.0})],
                main_before=1.9, main_after=1.5, network={"bottleneck_lanes": 3, "speed_bottleneck": 12.5})]
    return out


def batch_cc6e() -> list[dict]:
    """The lane-drop plant with cc6 0 and the geometry that loosened the baseline's queue (pre_drop 600 m:
    speed 1.02, slow share 1.12; accel lane 500 m), and with a startup delay."""
    out = [one("cc6 0 pre600", extra={"cc6": 0.0}, network={"pre_drop_length": 600.0}),
           one("cc6 0 pre300", extra={"cc6": 0.0}, network={"pre_drop_length": 300.0}),
           one("cc6 0 accel500", extra={"cc6": 0.0}, network={"accel_length": 500.0}),
           one("cc6 0 cc1 1.1 mg8 pre600", cc1=1.1, mg=8.0, extra={"cc6": 0.0}, network={"pre_drop_length": 600.0}),
           one("cc6 0 startup 2", extra={"cc6": 0.0}, car={"startupDelay": 2.0}),
           one("cc6 0 pre600 accel500", extra={"cc6": 0.0}, network={"pre_drop_length": 600.0, "accel_length": 500.0})]
    return out


def batch_cc6f() -> list[dict]:
    """cc6 0 on the lane-drop plant with what might raise the discharge or damp the stops without a
    shorter headway: lane-change calm, faster starts, a softer braking bound, more uniform desired speeds."""
    return [one("cc6 0 lcSpeedGain 0.2", extra={"cc6": 0.0}, car={"lcSpeedGain": 0.2}),
            one("cc6 0 lcKeepRight 0", extra={"cc6": 0.0}, car={"lcKeepRight": 0.0}),
            one("cc6 0 sf sd 0.05", extra={"cc6": 0.0}, car={"speedFactor": "normc(1,0.05,0.9,1.1)"}),
            one("cc6 0 cc8 6 cc9 3 accel 6", extra={"cc6": 0.0, "cc8": 6.0, "cc9": 3.0}, car={"accel": 6.0}),
            one("cc6 0 decel 3", extra={"cc6": 0.0}, car={"decel": 3.0}),
            one("cc6 0 lcAssertive 3", extra={"cc6": 0.0}, car={"lcAssertive": 3.0})]


def batch_mix2() -> list[dict]:
    """Heterogeneity across the cc6 trade-off: cc6-0 drivers (slow waves, more flow spread) mixed with
    looser / default drivers (a faster queue)."""
    Z = {"cc6": 0.0}
    return [cand("mix cc6 0 1.4/6 + 1.0/8", [(0.5, 1.4, 6.0, dict(Z)), (0.5, 1.0, 8.0, dict(Z))]),
            cand("mix cc6 0 1.4/6 + cc6 def 1.4/6", [(0.5, 1.4, 6.0, dict(Z)), (0.5, 1.4, 6.0, {})]),
            cand("mix cc6 0 1.4/6 + cc6 def 1.0/8", [(0.5, 1.4, 6.0, dict(Z)), (0.5, 1.0, 8.0, {})]),
            cand("mix cc6 0 1.2/6 + 1.0/8 + 1.6/6", [(1 / 3, 1.2, 6.0, dict(Z)), (1 / 3, 1.0, 8.0, dict(Z)), (1 / 3, 1.6, 6.0, dict(Z))]),
            cand("mix 70% cc6 0 1.4/6 + 30% 0.9/9", [(0.7, 1.4, 6.0, dict(Z)), (0.3, 0.9, 9.0, dict(Z))])]


TRUCK_I80 = {"length": 15.0, "minGap": 6.0, "accel": 1.5}  # a tractor-trailer-like length; W99 like the cars, slower
TRUCK_I80_CF = {"cc0": 6.0, "cc1": 1.8, "cc2": 8.0, "cc7": 0.25, "cc8": 1.5, "cc9": 0.8}


def batch_trucks() -> list[dict]:
    """(b): trucks of 15 m (I-80's heavy vehicles are 12-20 m) with W99 parameters of their own, with the
    best mix and with cc6 0."""
    T = dict(truck=dict(TRUCK_I80), truck_cf_params=dict(TRUCK_I80_CF))
    out = []
    for ts in (0.05, 0.1):
        out.append(half(f"mix 1.2/5 1.6/7 trucks15 {ts:g}", (1.2, 5.0), (1.6, 7.0), truck_share=ts, **json.loads(json.dumps(T))))
    out.append(one("preset trucks15 0.05", truck_share=0.05, **json.loads(json.dumps(T))))
    out.append(one("cc6 0 trucks15 0.05", extra={"cc6": 0.0}, truck_share=0.05, **json.loads(json.dumps(T))))
    out.append(one("cc6 0 cc1 1.1 mg8 trucks15 0.05", cc1=1.1, mg=8.0, extra={"cc6": 0.0}, truck_share=0.05,
                   **json.loads(json.dumps(T))))
    return out


def batch_mix3() -> list[dict]:
    """A variant inherits the car's cf_params unless it overrides them, so the 'cc6 def' mixes of batch mix2
    were all cc6 0 (identical to their cc6-0 twins); here the default-cc6 half says cc6 = 11.44 (SUMO's
    W99 default) explicitly. And cc6 11.44 / 8 alone (cc6 6 gave exactly the preset's numbers)."""
    Z = {"cc6": 0.0}
    return [one("cc6 11.44", extra={"cc6": 11.44}), one("cc6 8", extra={"cc6": 8.0}),
            cand("mix cc6 0 1.4/6 + cc6 11.44 1.4/6", [(0.5, 1.4, 6.0, dict(Z)), (0.5, 1.4, 6.0, {"cc6": 11.44})]),
            cand("mix cc6 0 1.4/6 + cc6 11.44 1.0/8", [(0.5, 1.4, 6.0, dict(Z)), (0.5, 1.0, 8.0, {"cc6": 11.44})])]


def batch_last() -> list[dict]:
    """The two best seed-0 candidates combined (cc6 5; mix 1.2/5 1.6/7), and cc6 4-5 with a looser queue."""
    return [cand("mix 1.2/5 1.6/7 cc6 5", [(0.5, 1.2, 5.0, {"cc6": 5.0}), (0.5, 1.6, 7.0, {})]),
            one("cc6 5 seg3k", extra={"cc6": 5.0}, network={"segment_length": 3000.0}),
            one("cc6 4 cc1 1.1 mg8", cc1=1.1, mg=8.0, extra={"cc6": 4.0}),
            one("cc6 5 cc1 1.2 mg7", cc1=1.2, mg=7.0, extra={"cc6": 5.0})]


def batch_models() -> list[dict]:
    """A minority of drivers with a stable car-following model (IDM, Krauss) among W99 drivers: IDM and
    Krauss alone jam the lane drop or queue without waves (first and second search)."""
    out = []
    idm = {"id": "car1", "car": {"carFollowModel": "IDM", "accel": 1.5, "decel": 2.0, "tau": 1.0, "minGap": 2.5},
           "cf_params": {"delta": 4.0}, "cf_replace": True}
    krauss = {"id": "car1", "car": {"carFollowModel": "Krauss", "accel": 2.6, "decel": 4.5, "tau": 1.0, "minGap": 2.5,
                                    "sigma": 0.5}, "cf_params": {}, "cf_replace": True}
    for name, v, share, cc6 in (("30% IDM, W99 cc6 0", idm, 0.3, 0.0), ("50% IDM, W99 cc6 0", idm, 0.5, 0.0),
                                ("30% IDM, W99 preset", idm, 0.3, None), ("30% Krauss, W99 cc6 0", krauss, 0.3, 0.0)):
        c = one(name, extra={} if cc6 is None else {"cc6": cc6})
        c["variants"] = [{**json.loads(json.dumps(v)), "share": share}]
        out.append(c)
    return out


def batch_models2() -> list[dict]:
    """30 % IDM among the preset's W99 drivers slowed the waves (1.20) and spread the flow (0.98) but
    jammed (speed 0.76, slow share 4.2): fewer, brisker IDM drivers; Krauss minorities."""
    def idm(a, T, mg):
        return {"id": "car1", "car": {"carFollowModel": "IDM", "accel": a, "decel": 2.0, "tau": T, "minGap": mg},
                "cf_params": {"delta": 4.0}, "cf_replace": True}

    def krauss(sig):
        return {"id": "car1", "car": {"carFollowModel": "Krauss", "accel": 2.6, "decel": 4.5, "tau": 1.0,
                                      "minGap": 2.5, "sigma": sig}, "cf_params": {}, "cf_replace": True}
    out = []
    for name, v, share in (("15% IDM a1.5 T1", idm(1.5, 1.0, 2.5), 0.15), ("30% IDM a2 T0.8 mg2", idm(2.0, 0.8, 2.0), 0.3),
                           ("15% IDM a2 T0.8 mg2", idm(2.0, 0.8, 2.0), 0.15), ("30% IDM a2.5 T0.6 mg2", idm(2.5, 0.6, 2.0), 0.3),
                           ("30% Krauss s0.5, W99 preset", krauss(0.5), 0.3), ("30% Krauss s0.2, W99 preset", krauss(0.2), 0.3)):
        c = one(name)
        c["variants"] = [{**v, "share": share}]
        out.append(c)
    return out


def batch_models3() -> list[dict]:
    """Around '30% IDM a2.5 T0.6 mg2' (J 0.74: flow 0.98, wave 1.54, flow cv 0.80, but density 1.10, slow
    share 2.09): a looser queue from longer gaps of either population."""
    def idm(a, T, mg):
        return {"id": "car1", "car": {"carFollowModel": "IDM", "accel": a, "decel": 2.0, "tau": T, "minGap": mg},
                "cf_params": {"delta": 4.0}, "cf_replace": True}
    out = []
    for name, cc1, mg, v, share in (("30% IDM a2.5 T0.6 mg2 + W99 1.1/8", 1.1, 8.0, idm(2.5, 0.6, 2.0), 0.3),
                                    ("30% IDM a2.5 T0.6 mg4", 1.4, 6.0, idm(2.5, 0.6, 4.0), 0.3),
                                    ("30% IDM a2.5 T0.8 mg4", 1.4, 6.0, idm(2.5, 0.8, 4.0), 0.3),
                                    ("30% IDM a2.5 T0.6 mg6", 1.4, 6.0, idm(2.5, 0.6, 6.0), 0.3),
                                    ("20% IDM a2.5 T0.6 mg2 + W99 1.2/7", 1.2, 7.0, idm(2.5, 0.6, 2.0), 0.2)):
        c = one(name, cc1=cc1, mg=mg)
        c["variants"] = [{**v, "share": share}]
        out.append(c)
    return out


def batch_models4() -> list[dict]:
    """Around '30% IDM a2.5 T0.6 mg2 + W99 1.1/8' (6 of 8 in range on seed 0: slow share 1.75, wave 1.78 out)."""
    def idm(a, T, mg):
        return {"id": "car1", "car": {"carFollowModel": "IDM", "accel": a, "decel": 2.0, "tau": T, "minGap": mg},
                "cf_params": {"delta": 4.0}, "cf_replace": True}
    out = []
    for name, cc1, mg, extra, v, share in (
            ("30% IDM + W99 1.1/9", 1.1, 9.0, {}, idm(2.5, 0.6, 2.0), 0.3),
            ("30% IDM + W99 1.0/8", 1.0, 8.0, {}, idm(2.5, 0.6, 2.0), 0.3),
            ("40% IDM + W99 1.1/8", 1.1, 8.0, {}, idm(2.5, 0.6, 2.0), 0.4),
            ("30% IDM + W99 1.1/8 cc6 3", 1.1, 8.0, {"cc6": 3.0}, idm(2.5, 0.6, 2.0), 0.3),
            ("30% IDM T0.5 + W99 1.1/8", 1.1, 8.0, {}, idm(2.5, 0.5, 2.0), 0.3)):
        c = one(name, cc1=cc1, mg=mg, extra=extra)
        c["variants"] = [{**v, "share": share}]
        out.append(c)
    return out


def batch_models5() -> list[dict]:
    """Around '30% IDM + W99 1.1/9' (J 0.64): slower waves (cc6 4-5) and a looser queue (longer W99 gaps),
    softer or brisker IDM drivers."""
    def idm(a, T, mg, b=2.0):
        return {"id": "car1", "car": {"carFollowModel": "IDM", "accel": a, "decel": b, "tau": T, "minGap": mg},
                "cf_params": {"delta": 4.0}, "cf_replace": True}
    out = []
    for name, cc1, mg, extra, v, share in (
            ("30% IDM + W99 1.1/9 cc6 5", 1.1, 9.0, {"cc6": 5.0}, idm(2.5, 0.6, 2.0), 0.3),
            ("30% IDM + W99 1.1/9 cc6 4", 1.1, 9.0, {"cc6": 4.0}, idm(2.5, 0.6, 2.0), 0.3),
            ("30% IDM + W99 1.2/9", 1.2, 9.0, {}, idm(2.5, 0.6, 2.0), 0.3),
            ("30% IDM + W99 1.1/10", 1.1, 10.0, {}, idm(2.5, 0.6, 2.0), 0.3),
            ("20% IDM + W99 1.1/9", 1.1, 9.0, {}, idm(2.5, 0.6, 2.0), 0.2),
            ("30% IDM b1.5 + W99 1.1/9", 1.1, 9.0, {}, idm(2.5, 0.6, 2.0, b=1.5), 0.3),
            ("30% IDM a3 + W99 1.1/9", 1.1, 9.0, {}, idm(3.0, 0.6, 2.0), 0.3)):
        c = one(name, cc1=cc1, mg=mg, extra=extra)
        c["variants"] = [{**v, "share": share}]
        out.append(c)
    return out


BATCHES = {"models5": batch_models5, "models4": batch_models4, "models3": batch_models3, "models2": batch_models2, "models": batch_models, "last": batch_last, "mix3": batch_mix3, "trucks": batch_trucks, "mix2": batch_mix2, "cc6f": batch_cc6f, "cc6e": batch_cc6e, "cc6d": batch_cc6d, "cc6c": batch_cc6c, "speedneck5": batch_speedneck5, "speedneck4": batch_speedneck4, "speedneck3": batch_speedneck3, "speedneck2": batch_speedneck2, "speedneck": batch_speedneck, "cc6b": batch_cc6b, "mix": batch_mix, "react": batch_react, "react2": batch_react2, "geom": batch_geom, "react3": batch_react3,
           "cc6": batch_cc6}

if __name__ == "__main__":
    json.dump(BATCHES[sys.argv[1]](), sys.stdout, indent=0)
