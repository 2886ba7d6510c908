"""calibkit laser IMAGE --model M: the ceiling height from the laser dot; laser calibrate: the rig."""


def register(sub):
    la = sub.add_parser("laser", help="ceiling height from the laser dot (or: laser calibrate SHOTS ...)",
                        description="calibkit laser IMAGE --model M [--baseline 0.22]: ceiling height from the "
                        "laser dot.  calibkit laser calibrate (SHOTS.csv | IMAGE=HEIGHT ...) --model M "
                        "--baseline 0.22 -o RIG.json: fit the laser's direction from shots at known heights.")
    la.add_argument("args", nargs="+", metavar="IMAGE | calibrate SHOTS")
    la.add_argument("--model", required=True)
    la.add_argument("--baseline", type=float, default=0.22, metavar="METRES")
    la.add_argument("--tilt", type=float, default=0.0, metavar="DEG", help="the laser's known tilt")
    la.add_argument("--rig", metavar="RIG.json", help="a rig from `calibkit laser calibrate` (replaces --tilt)")
    la.add_argument("--band", type=float, metavar="PX", help="search this far either side of the laser's curve")
    la.add_argument("--fit", default="direction", choices=["direction", "tilt", "line"], help="(calibrate)")
    la.add_argument("-o", "--output", metavar="RIG.json", help="(calibrate) where to write the rig")
    la.add_argument("--json", action="store_true")
    la.set_defaults(run=run)


def run(a):
    from ..errors import CalibkitError
    from ..ceiling.laser import cmd_laser, cmd_laser_calibrate
    if a.args[0] == "calibrate":
        if not a.output or len(a.args) < 2:
            raise CalibkitError("laser calibrate needs shots (SHOTS.csv or IMAGE=HEIGHT ...) and -o RIG.json")
        shots = a.args[1] if len(a.args) == 2 and "=" not in a.args[1] else a.args[1:]
        return cmd_laser_calibrate(shots, a.model, a.baseline, a.output, fit=a.fit, as_json=a.json)
    if len(a.args) != 1:
        raise CalibkitError("laser takes one IMAGE (or: laser calibrate SHOTS ...)")
    return cmd_laser(a.args[0], a.model, a.baseline, a.tilt, as_json=a.json, rig_path=a.rig, band_px=a.band)
