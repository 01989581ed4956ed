"""The options a scenario's `network.extra_args` and `sumo.extra_args` may pass: an allow-list.

A scenario file may be shared, so its extra options must not make netgenerate, netconvert or SUMO
write files (`--fcd-output`, `--plain-output-prefix`, `-o`, `--save-configuration`, `--log`, ...)
or read others (`-c`, `--*-files`). Only the options listed here pass; everything else, short
options (`-o`) included, is refused with one line naming the file and the field
(`scenarios/x.toml: sumo.extra_args[0]: '--fcd-output' is not an allowed SUMO option ...`).

Provenance of the lists: `netgenerate --help`, `netconvert --help` and `sumo --help` of SUMO 1.28,
every option of the sections that shape the network (netgenerate / netconvert: Grid, Spider and
Random Network, Processing, Building Defaults, TLS Building, Ramp Guessing, Edge Removal,
Unregulated Nodes, Junctions, Pedestrian, Bicycle) or the simulation (sumo: Processing, Routing),
plus `--no-warnings` and `--aggregate-warnings` (sumo also `--duration-log.statistics` and
`--step-log.period`), less every option whose value is a FILE and the options the harness sets
itself (those name the scenario field to set instead). None of the sections Output,
Configuration, Input, Report (but for the above) or the sumo devices is allowed.
tests/test_scenario.py checks each name against the installed tools' --help.

Arguments are read as SUMO reads them: `--name=value`, or `--name value` where an option that
takes a value consumes the next argument whatever it is, and a boolean option consumes the next
one only when it does not start with '-' (then it must be a boolean word). A trailing `=` below
marks an option that takes a value.
"""

from __future__ import annotations

from sim.common.checked import CheckedError

__all__ = ["NETCONVERT_OPTIONS", "NETGENERATE_OPTIONS", "SUMO_OPTIONS", "check_extra_args"]


def _table(text: str) -> dict[str, bool]:
    """'a= b' -> {'--a': True, '--b': False} (True: the option takes a value)."""
    return {f"--{w.rstrip('=')}": w.endswith("=") for w in text.split()}


_NETWORK_COMMON = """
aggregate-warnings= bikelanes.guess bikelanes.guess.exclude= bikelanes.guess.from-permissions
bikelanes.guess.max-speed= bikelanes.guess.min-speed= check-lane-foes.all
check-lane-foes.roundabout crossings.guess crossings.guess.roundabout-priority
crossings.guess.speed-threshold= default.allow= default.bikelane-width=
default.connection-length= default.connection.cont-pos= default.crossing-speed=
default.crossing-width= default.disallow= default.friction= default.junctions.keep-clear
default.junctions.radius= default.junctions.type= default.priority= default.right-of-way=
default.sidewalk-width= default.spreadtype= default.type= default.walkingarea-speed= edges.join
flip-y-axis fringe.guess fringe.guess.speed-threshold= geometry.max-grade=
geometry.max-grade.fix geometry.max-segment-length= geometry.remove
geometry.remove.keep-edges.explicit= geometry.remove.max-junction-size=
geometry.remove.min-length= geometry.remove.width-tolerance= geometry.split
internal-junctions.vehicle-width= junctions.endpoint-shape junctions.higher-speed
junctions.internal-link-detail= junctions.join junctions.join-dist= junctions.join-reset
junctions.join-same= junctions.join-turns junctions.join.parallel-threshold=
junctions.left-before-right junctions.limit-turn-speed= junctions.limit-turn-speed.min-angle=
junctions.limit-turn-speed.min-angle.railway= junctions.limit-turn-speed.warn.straight=
junctions.limit-turn-speed.warn.turn= junctions.minimal-shape
junctions.right-before-left.speed-threshold= junctions.scurve-stretch= junctions.small-radius=
keep-edges.explicit= keep-edges.in-boundary= keep-edges.in-geo-boundary= keep-edges.min-speed=
keep-lanes.min-width= keep-nodes-unregulated keep-nodes-unregulated.district-nodes
keep-nodes-unregulated.explicit= lefthand max-join-ids= no-internal-links no-left-connections
no-turnarounds no-turnarounds.except-deadend no-turnarounds.except-turnlane
no-turnarounds.fringe no-turnarounds.geometry no-turnarounds.tls numerical-ids
numerical-ids.edge-start= numerical-ids.node-start= offset.disable-normalization offset.x=
offset.y= offset.z= opposites.guess opposites.guess.fix-lengths rectangular-lane-cut
remove-edges.explicit= roundabouts.guess roundabouts.guess.max-length=
roundabouts.visibility-distance= sidewalks.guess sidewalks.guess.exclude=
sidewalks.guess.from-permissions sidewalks.guess.max-speed= sidewalks.guess.min-speed=
tls.allred.time= tls.crossing-clearance.time= tls.crossing-min.time= tls.cycle.time=
tls.discard-simple tls.green.time= tls.group-signals tls.guess tls.guess.joining
tls.guess.threshold= tls.half-offset= tls.ignore-internal-junction-jam tls.join tls.join-dist=
tls.join-exclude= tls.left-green.time= tls.max-dur= tls.min-dur= tls.minor-left.max-speed=
tls.nema.red= tls.nema.vehExt= tls.nema.yellow= tls.no-mixed tls.quarter-offset= tls.rebuild
tls.red.time= tls.scramble.time= tls.set= tls.uncontrolled-within tls.ungroup-signals tls.unset=
tls.yellow.min-decel= tls.yellow.patch-small tls.yellow.time= walkingareas
walkingareas.join-dist=
"""

_NETGENERATE_ONLY = """
bidi-probability= grid.x-attach-length= grid.x-length= grid.x-number= grid.y-attach-length=
grid.y-length= grid.y-number= perturb-x= perturb-y= perturb-z=
railway.signal.permit-unsignalized= rand.connectivity= rand.grid rand.min-angle=
rand.neighbor-dist1= rand.neighbor-dist2= rand.neighbor-dist3= rand.neighbor-dist4=
rand.neighbor-dist5= rand.neighbor-dist6= rand.num-tries= random-lanenumber random-priority
random-type spider.omit-center turn-lanes.length=
"""

_NETCONVERT_ONLY = """
construction-date= dismiss-vclasses edges.join-tram-dist= flatten geometry.avoid-overlap
geometry.check-overlap= geometry.check-overlap.vertical-threshold=
geometry.junction-mismatch-threshold= geometry.max-angle= geometry.max-angle.fix
geometry.min-dist= geometry.min-radius= geometry.min-radius.fix geometry.min-radius.fix.railways
geometry.remove.keep-ptstops join-lanes junctions.attach-removed= junctions.join-exclude=
keep-edges.by-type= keep-edges.by-vclass= keep-edges.components= keep-edges.postload
plain.extend-edge-shape ptline.match-dist= ramps.guess ramps.guess-acceleration-lanes
ramps.max-ramp-speed= ramps.min-highway-speed= ramps.min-weave-length= ramps.no-split
ramps.ramp-length= ramps.set= ramps.unset= remove-edges.by-type= remove-edges.by-vclass=
remove-edges.isolated speed-in-kmh speed.factor= speed.minimum= speed.offset= tls.discard-loaded
tls.guess-signals tls.guess-signals.dist= tls.guess-signals.slack= tls.taz-nodes
"""

_SUMO = """
aggregate-warnings= collision.check-junctions.mingap= collision.mingap-factor=
collision.stoptime= default.action-step-length= default.carfollowmodel= default.departlane=
default.departspeed= default.emergencydecel= default.speeddev=
device.rerouting.adaptation-interval= device.rerouting.adaptation-steps=
device.rerouting.adaptation-weight= device.rerouting.bike-speeds device.rerouting.cch-ensemble=
device.rerouting.cch-update-threshold.constant= device.rerouting.cch-update-threshold.factor=
device.rerouting.deterministic device.rerouting.explicit=
device.rerouting.init-with-loaded-weights device.rerouting.invalidation device.rerouting.mode=
device.rerouting.period= device.rerouting.pre-period= device.rerouting.probability=
device.rerouting.railsignal device.rerouting.synchronize device.rerouting.threads=
device.rerouting.threshold.constant= device.rerouting.threshold.factor=
device.rerouting.with-taz duration-log.statistics eager-insert emergency-insert
emergencydecel.warning-threshold= extrapolate-departpos ignore-accidents
ignore-junction-blocker= insertion-checks= intermodal-collision.action=
intermodal-collision.stoptime= keep-after-arrival= lanechange.duration=
lanechange.overtake-right mapmatch.distance= mapmatch.junctions mapmatch.taz max-depart-delay=
max-num-persons= max-num-teleports= max-num-vehicles= no-internal-links no-warnings
overhead-wire.recuperation overhead-wire.solver overhead-wire.substation-current-limits
parking.maneuver pedestrian.jupedsim.exit-tolerance= pedestrian.jupedsim.model=
pedestrian.jupedsim.range-geometry-repulsion= pedestrian.jupedsim.range-neighbor-repulsion=
pedestrian.jupedsim.step-length= pedestrian.jupedsim.strength-geometry-repulsion=
pedestrian.jupedsim.strength-neighbor-repulsion= pedestrian.striping.dawdling=
pedestrian.striping.jamfactor= pedestrian.striping.jamtime=
pedestrian.striping.jamtime.crossing= pedestrian.striping.jamtime.narrow=
pedestrian.striping.legacy-departposlat pedestrian.striping.mingap-to-vehicle=
pedestrian.striping.reserve-oncoming= pedestrian.striping.reserve-oncoming.junctions=
pedestrian.striping.reserve-oncoming.max= pedestrian.striping.stripe-width=
pedestrian.striping.walkingarea-detail= pedestrian.timegap-crossing=
person-device.rerouting.deterministic person-device.rerouting.explicit=
person-device.rerouting.mode= person-device.rerouting.period=
person-device.rerouting.probability= person-device.rerouting.scope= persontrip.default.group=
persontrip.ride-public-line persontrip.taxi.waiting-time= persontrip.transfer.car-walk=
persontrip.transfer.taxi-walk= persontrip.transfer.walk-taxi= persontrip.walk-opposite-factor=
persontrip.walkfactor= railsignal-moving-block railsignal.default-classes=
railsignal.max-block-length= railsignal.moving-block.default-classes=
railsignal.moving-block.max-dist= railway.max-train-length= random-depart-offset=
replay-rerouting ride.stop-tolerance= route-steps= routing-algorithm= scale= scale-suffix=
slope-centered sloppy-insert startup-wait-threshold= step-log.period= step-method.ballistic
threads= time-to-impatience= time-to-teleport.bidi= time-to-teleport.disconnected=
time-to-teleport.highways= time-to-teleport.highways.min-speed=
time-to-teleport.railsignal-deadlock= time-to-teleport.remove time-to-teleport.remove-constraint
time-to-teleport.ride= tls.actuated.detector-length= tls.actuated.jam-threshold=
tls.actuated.show-detectors tls.all-off tls.delay_based.detector-range= tls.yellow.min-decel=
use-stop-ended use-stop-started waiting-time-memory= weights.minor-penalty=
weights.priority-factor= weights.random-factor= weights.random-factor.dynamic
weights.reversal-penalty= weights.separate-turns= weights.tls-penalty=
weights.turnaround-penalty=
"""

NETGENERATE_OPTIONS = _table(_NETWORK_COMMON + _NETGENERATE_ONLY)
NETCONVERT_OPTIONS = _table(_NETWORK_COMMON + _NETCONVERT_ONLY)
SUMO_OPTIONS = _table(_SUMO)

# Options the harness sets itself, and the scenario field that sets them.
_NETWORK_OWNED = {
    "--default.lanenumber": "network.lanes", "--default.lanewidth": "network.lane_width_m",
    "--default.speed": "network.speed_mps", "--junctions.corner-detail": "network.corner_detail",
    "--tls.default-type": "network.tls_type", "--tls.layout": "network.tls_layout",
    "--turn-lanes": "network.left_turn_lanes", "--grid": "network.generator",
    "--spider": "network.generator", "--rand": "network.generator",
    "--grid.number": "network.grid.number", "--grid.length": "network.grid.length_m",
    "--grid.attach-length": "network.grid.attach_length_m",
    "--spider.arm-number": "network.spider.arms",
    "--spider.circle-number": "network.spider.circles",
    "--spider.space-radius": "network.spider.radius_m",
    "--spider.attach-length": "network.spider.attach_length_m",
    "--rand.iterations": "network.rand.iterations", "--seed": "network.rand.seed",
    "--rand.min-distance": "network.rand.min_distance_m",
    "--rand.max-distance": "network.rand.max_distance_m",
    "--no-warnings": "nothing (the harness always passes it)",
}
_SUMO_OWNED = {
    "--step-length": "step_length_s", "--seed": "the command's --seeds",
    "--lateral-resolution": "sumo.lateral_resolution_m",
    "--pedestrian.model": "sumo.pedestrian_model",
    "--collision.check-junctions": "sumo.collision_check_junctions",
    "--collision.action": "sumo.collision_action", "--time-to-teleport": "sumo.time_to_teleport_s",
    "--ignore-route-errors": "sumo.ignore_route_errors",
    "--no-step-log": "nothing (the harness always passes it)",
    "--duration-log.disable": "nothing (the harness always passes it)",
}
_TOOLS = {"netgenerate": (NETGENERATE_OPTIONS, _NETWORK_OWNED),
          "netconvert": (NETCONVERT_OPTIONS, _NETWORK_OWNED),
          "network": ({**NETGENERATE_OPTIONS, **NETCONVERT_OPTIONS}, _NETWORK_OWNED),
          "SUMO": (SUMO_OPTIONS, _SUMO_OWNED)}
_BOOL_WORDS = {"true", "false", "on", "off", "yes", "no", "1", "0", "t", "f", "x"}


def _refused(tool: str, name: str, owned: dict[str, str], i: int) -> CheckedError:
    if name in owned:
        return CheckedError(f"{name!r} is set by the harness; set {owned[name]} instead",
                            field=f"extra_args[{i}]")
    return CheckedError(f"{name!r} is not an allowed {tool} option (only options that write and "
                        "read no file pass; the list: sim.scenario.extra_args, docs/scenarios.md)",
                        field=f"extra_args[{i}]")


def _check_bool(name: str, value: str, i: int) -> None:
    if value.lower() not in _BOOL_WORDS:
        raise CheckedError(f"{name!r} takes true or false, got {value!r}",
                           field=f"extra_args[{i}]")


def check_extra_args(args: tuple[str, ...], tool: str) -> None:
    """Check a scenario's extra options for `tool` ('netgenerate', 'netconvert', 'network' for
    either, or 'SUMO') against the allow-list, reading them as SUMO does (module docstring).

    Raises CheckedError with field `extra_args[i]` (one line) for an option not on the list (a
    short option, an output or file option, one the harness sets itself), an option that takes
    a value given none, a boolean given a value that is not a boolean word, and a bare value.
    """
    allowed, owned = _TOOLS[tool]
    i = 0
    while i < len(args):
        name, eq, value = args[i].partition("=")
        if not name.startswith("-"):
            raise CheckedError(f"expected an option, got {args[i]!r}", field=f"extra_args[{i}]")
        if name not in allowed:
            raise _refused(tool, name, owned, i)
        nxt = args[i + 1] if i + 1 < len(args) else None
        if eq and not allowed[name]:
            _check_bool(name, value, i)
        elif not eq and allowed[name]:  # the next argument is the value, whatever it is
            if nxt is None:
                raise CheckedError(f"{name!r} needs a value", field=f"extra_args[{i}]")
            i += 1
        elif not eq and nxt is not None and not nxt.startswith("-"):  # a boolean's value
            _check_bool(name, nxt, i + 1)
            i += 1
        i += 1
