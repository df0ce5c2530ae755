"""Command-line interface ``forklift-ftc`` (thin: parse -> API -> write).

Commands: ``reproduce`` (the paper's experiment), ``simulate`` (a TOML scenario), ``design``
(print the design reports), ``check`` (existence checks with verdicts), ``diagnose`` (run the
observer over a recorded log), ``monitor`` (the diagnoser live on a CAN bus), ``isolate``
(observer-bank isolation study), ``schedule`` (fixed vs gain-scheduled design on the forklift
family), ``envelope`` (the forklift across a speed/load profile within one run), ``calibrate`` (the detection threshold calibrated on healthy logs or a campaign).  Bad input gives a one-line error and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .errors import ForkliftFTCError, ParameterError
from .io.logs import FORMATS as LOG_FORMATS

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _number_arg(text: str, *, positive: bool) -> float:
    """A finite number from the command line, > 0 (``positive``) or >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 if positive else v >= 0) or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a {'positive finite number' if positive else 'finite number >= 0'}, "
                                         f"got {text}")
    return v


def _positive_float(text: str) -> float:
    return _number_arg(text, positive=True)


def _nonneg_float(text: str) -> float:
    return _number_arg(text, positive=False)


def _out_dir(text: str) -> Path:
    """An output directory: absent (created later) or a directory, under no regular file."""
    p = Path(text)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise argparse.ArgumentTypeError(f"must be a directory, given a file: {text}" if q == p else
                                                 f"must be a directory, given {text} under the file {q}")
            break
    return p


def _out_file(text: str) -> Path:
    """An output file: absent (created) or a file, not a directory."""
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"must be a file to write, given a directory: {text}")
    return p



#: names of forklift_ftc.models.literature's plants, for --literature (kept in step by a test)
LITERATURE_NAMES = ("dc-motor", "pitch", "b747", "b747-heading", "quadruple-tank", "pendulum", "helicopter",
                    "mass-chain")

def build_parser() -> argparse.ArgumentParser:
    from .design.observer import OBSERVER_PRESETS

    p = _Parser(prog="forklift-ftc", description="Sensor fault diagnosis and FTC based on sliding mode theory.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("reproduce", help="run the paper's scenarios S1-S8 and write figures and metrics")
    r.add_argument("--scenario", action="append", metavar="S1..S8|all",
                   help="scenario to run (repeatable; default all)")
    r.add_argument("--dt", "--sample-time", dest="dt", type=_positive_float, default=1e-4,
                   help="sample time of the sensors, observer and controller [s] (default 1e-4)")
    r.add_argument("--discretisation", choices=("zoh", "euler"), default="zoh",
                   help="truth and observer model over a sample: exact with the input held (zoh, default) or "
                        "forward Euler (the behaviour before sampled-data truth)")
    r.add_argument("--out", type=_out_dir, default=Path("out"), help="output directory (default ./out)")
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    r.add_argument("--physical", action="store_true", help="use A_phys (restoring aligning torque)")
    r.add_argument("--no-uncertainty", action="store_true", help="simulate without dA, dB")
    r.add_argument("--observer-preset", default="default",
                   help="observer option set: " + ", ".join(OBSERVER_PRESETS) + " (theory §8 rows; lmi = Algorithm B)")
    r.add_argument("--json", action="store_true", help="print metrics.json to stdout instead of the table")
    r.add_argument("--engine", choices=("scalar", "simd", "c"), default="scalar",
                   help="single-run engine (as for simulate; simd compiles once per scenario structure)")

    s = sub.add_parser("simulate", help="simulate a user scenario from a TOML file")
    s.add_argument("--config", type=Path, required=True, help="scenario file (see examples/*.toml)")
    s.add_argument("--out", type=_out_dir, default=Path("out"), help="output directory (default ./out)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--csv", action="store_true", help="also write the trajectories as CSV")
    s.add_argument("--log-every", type=int, default=None, metavar="K",
                   help="log every K-th step for figures/CSV (default: 1 ms); 1 gives logs that "
                        "'diagnose' replays exactly")
    s.add_argument("--engine", choices=("scalar", "simd", "c"), default="scalar",
                   help="single-run engine: the scalar kernel (default), the kernel generated for the "
                        "scenario (faster per step; compiles once per structure, about 4 s) or the scalar "
                        "step printed as C (a check of the C, theory §6.1; needs a C compiler)")

    g = sub.add_parser("codegen", help="print a design's run-time step as a C99 project for an ECU (theory §6.1)")
    gsrc = g.add_mutually_exclusive_group(required=True)
    gsrc.add_argument("--config", type=Path, help="scenario file: its observer, controller, reference and theta")
    gsrc.add_argument("--plant", type=Path, help="plant file: its default observer only (the input comes from "
                                                 "the log, main.c reads it)")
    g.add_argument("--monitored", help="comma-separated monitored sensors (default: the file's)")
    g.add_argument("--dt", type=_positive_float, default=None,
                   help="sample time [s] (with --plant; default 1e-3; a --config scenario gives its own)")
    g.add_argument("--out", type=_out_dir, required=True, help="directory for ftc.h, ftc.c, main.c and the Makefile")
    g.add_argument("--float", choices=("double", "single"), default="double", help="scalar type of the build")
    g.add_argument("--reference", choices=("input", "table"), default="input",
                   help="where ftc_step's reference comes from: its argument r (default; an ECU's driver command, "
                        "with no controller the applied input) or the scenario's steps compiled in (table: with "
                        "--config)")
    g.add_argument("--build", action="store_true", help="also compile it (cc, -Werror) and print the stack use "
                                                        "of ftc_step and the library's undefined symbols")
    g.add_argument("--json", action="store_true", help="print the summary as JSON")

    d = sub.add_parser("design", help="print the observer and controller design reports")
    src = d.add_mutually_exclusive_group()
    src.add_argument("--config", type=Path, help="scenario file (default: the paper's design)")
    src.add_argument("--plant", type=Path, help="plant file (matrices + names, optional monitored)")
    src.add_argument("--literature", choices=LITERATURE_NAMES, metavar="NAME",
                     help="a plant from the literature (forklift_ftc.models.literature): "
                          + ", ".join(LITERATURE_NAMES) + " (monitored: --monitored, default its first sensor)")
    d.add_argument("--monitored", help="comma-separated monitored sensors (with --plant)")
    d.add_argument("--dt", type=_positive_float, default=None,
                   help="sample step for the loop gain (with --plant or --literature; default 1e-4; a scenario "
                        "gives its own)")
    d.add_argument("--compare", action="store_true", help="also compare Algorithm A with Algorithm B (LMI)")
    d.add_argument("--alpha", type=_positive_float, default=None,
                   help="decay rate of Algorithm B (with --compare; default 2)")
    d.add_argument("--dA-radius", type=_nonneg_float, default=None,
                   help="bound of ||dA||_2: design for that model error -- the adaptive threshold (theory §4.8, its "
                        "report printed), the observer's robust gain where the placed gain's bound fails (§4.9), the "
                        "default controller's gains (§5.10)")
    d.add_argument("--dB-radius", type=_nonneg_float, default=None,
                   help="bound of ||dB||_2 (with --dA-radius; default 0)")
    d.add_argument("--noise-sd", type=_nonneg_float, default=None,
                   help="largest sensor-noise standard deviation, every sensor (with --dA-radius)")
    d.add_argument("--gain-synthesis", choices=("place", "robust"), default=None,
                   help="Algorithm A's healthy-sensor gain: pole placement, or the robust LMI of theory §4.9 "
                        "(minimum H-infinity gain from the model error to the reconstruction; its rows from "
                        "--dA-radius/--dB-radius, every row without them)")
    d.add_argument("--robust-input-weight", type=_nonneg_float, default=None,
                   help="with --gain-synthesis robust: weight of the input directions (errors entering with "
                        "the input, e.g. a log slower than its loop), relative to a state row (theory §4.9)")
    d.add_argument("--json", action="store_true", help="print the reports as JSON")

    c = sub.add_parser("check", help="existence checks with verdicts (exit 1 if a condition fails)")
    src = c.add_mutually_exclusive_group()
    src.add_argument("--config", type=Path, help="scenario file (default: the paper plant)")
    src.add_argument("--plant", type=Path, help="plant file (matrices + names, optional monitored)")
    src.add_argument("--literature", choices=LITERATURE_NAMES, metavar="NAME",
                     help="a plant from the literature (forklift_ftc.models.literature): "
                          + ", ".join(LITERATURE_NAMES) + " (monitored: --monitored, default its first sensor)")
    c.add_argument("--monitored", help="comma-separated monitored sensors")
    c.add_argument("--per-sensor", action="store_true",
                   help="also check the paper-literal per-sensor modules (eqs 9-10)")
    c.add_argument("--json", action="store_true", help="print the reports as JSON")

    g = sub.add_parser("diagnose", help="run the observer over a recorded log (CSV: t, y_<sensor>, u_<input>)")
    g.add_argument("--log", type=Path, required=True, help="CSV log (e.g. written by simulate --csv)")
    src = g.add_mutually_exclusive_group()
    src.add_argument("--config", type=Path, help="scenario file giving plant, monitored set, observer options, theta")
    src.add_argument("--plant", type=Path, help="plant file (no output disturbance assumed)")
    g.add_argument("--monitored", help="comma-separated monitored sensors")
    g.add_argument("--out", type=_out_dir, help="write the diagnosis as CSV into this directory (with --signals also "
                   "diagnosis.parquet, verdict.json, fhat.png, signals.png and a self-contained report.html)")
    g.add_argument("--no-figures", action="store_true", help="with --signals --out: skip the PNG figures and the "
                   "HTML page")
    g.add_argument("--json", action="store_true", help="print the verdict as JSON")
    g.add_argument("--input-hold", choices=("zoh", "foh"), default="zoh",
                   help="how u moved between log samples: held (zoh, default: commanded at the log's rate) or "
                        "linear (foh: a log recorded slower than the loop)")
    g.add_argument("--kalman", action="store_true",
                   help="also run the Kalman bias filter baseline (theory §4.10) over the log and print its flags "
                        "(CSV logs)")
    g.add_argument("--cusum", action="store_true",
                   help="also run the CUSUM decision (theory §4.11) on the observer's r = |f_hat| / J and print its "
                        "alarm and isolated sensor (CSV logs; needs the uncertainty-aware threshold: [observer] "
                        "uncertainty in --config)")
    g.add_argument("--parity", action="store_true",
                   help="also run the exact parity relations (theory §4.12: the state rows no model error reaches, "
                        "from [observer] uncertainty in --config) over the log and print their flags (CSV logs)")
    g.add_argument("--kalman-ref", type=_positive_float, default=None,
                   help="typical ||x|| and ||u|| that turn the uncertainty radii into the filter's process noise "
                        "(with --kalman; default 1)")
    g.add_argument("--signals", type=Path, metavar="MAP.toml",
                   help="signal map: read a field log of any format (CSV, Parquet, MF4, CAN asc/blf/candump/trc) "
                        "through it, resampled onto dt (forklift_ftc.io.signals); without it: the CSV layout above")
    g.add_argument("--dbc", type=Path, help="DBC that decodes a CAN log (default: the map's [log] dbc)")
    g.add_argument("--format", choices=tuple(LOG_FORMATS),
                   help="log format (default: from the file's suffix)")
    g.add_argument("--dt", type=_positive_float, help="observer step [s] the log is resampled onto "
                   "(default: the map's, else the median record interval)")
    g.add_argument("--timeout", type=_positive_float, metavar="S",
                   help="a held record older than S seconds is a dropout (default 2.5 dt)")
    g.add_argument("--strict-order", action="store_true",
                   help="timestamps going backwards (beyond --order-tolerance) are an error instead of sorted")
    g.add_argument("--order-tolerance", type=float, metavar="S", help="backward steps up to S seconds are sorted "
                   "even with --strict-order (default 0)")
    g.add_argument("--calibration", type=Path, metavar="CAL.json",
                   help="decide with the threshold calibrated on healthy data (forklift-ftc calibrate, theory §4.14; "
                        "default: the --config scenario's [detection] calibration)")

    mo = sub.add_parser("monitor", help="run the diagnoser (and with --ftc the FTC) live on a CAN bus")
    mo.add_argument("--interface", required=True, help="python-can interface: socketcan, virtual, pcan, ...")
    mo.add_argument("--channel", required=True, help="its channel: can0, vcan0, a virtual bus name, ...")
    mo.add_argument("--signals", type=Path, required=True, metavar="MAP.toml",
                    help="signal map: which CAN signal feeds which sensor and input (forklift_ftc.io.signals)")
    mo.add_argument("--dbc", type=Path, help="DBC of the bus (default: the map's [log] dbc); it also defines the "
                                             "published FTC_DIAG / FTC_CMD messages unless --diag-dbc is given")
    mo.add_argument("--diag-dbc", type=Path, help="DBC defining FTC_DIAG (and FTC_CMD with --ftc), if not --dbc")
    src = mo.add_mutually_exclusive_group()
    src.add_argument("--config", type=Path, help="scenario file giving plant, monitored set, observer options, "
                                                 "theta, the controller and (default) dt")
    src.add_argument("--plant", type=Path, help="plant file (no output disturbance assumed)")
    mo.add_argument("--monitored", help="comma-separated monitored sensors")
    mo.add_argument("--ftc", action="store_true", help="run the FTC controller too and publish its command (FTC_CMD)")
    mo.add_argument("--dt", type=_positive_float, help="sample time [s] (default: the map's [resample] dt, else the "
                                                       "--config scenario's)")
    mo.add_argument("--timeout", type=_positive_float, metavar="S",
                    help="a held sample older than S seconds is a dropout (default: the map's, else 2.5 dt)")
    mo.add_argument("--lag", type=_nonneg_float, metavar="S",
                    help="a sample whose frames are not all there runs S seconds after its time (default: the timeout)")
    mo.add_argument("--duration", type=_positive_float, metavar="S", help="stop after S seconds (default: run until "
                                                                        "SIGINT / SIGTERM)")
    mo.add_argument("--every", type=int, default=1, metavar="K",
                    help="a JSON line every K samples (default 1; a sample at which a flag latches always has one)")
    mo.add_argument("--no-lines", action="store_true", help="no JSON line per sample (the summary only)")
    mo.add_argument("--calibration", type=Path, metavar="CAL.json",
                    help="decide with the threshold calibrated on healthy data (forklift-ftc calibrate, theory "
                         "§4.14; default: the --config scenario's [detection] calibration)")

    b = sub.add_parser("isolate", help="which observer-bank scheme isolates which fault pattern (forklift)")
    b.add_argument("--dt", type=_positive_float, default=1e-3, help="Euler step [s] (default 1e-3)")
    b.add_argument("--json", action="store_true", help="print the study as JSON records")

    h = sub.add_parser("schedule", help="fixed paper design vs the gain-scheduled design on the forklift family")
    h.add_argument("--scenario", action="append", metavar="S1..S8", help="scenario (repeatable; default S1 S2 S3)")
    h.add_argument("--speed", action="append", type=_positive_float, metavar="V",
                   help="speed [m/s] (repeatable; default 1.5 and 4)")
    h.add_argument("--load", type=float, default=3500.0, help="cargo load [kg] (default 3500)")
    h.add_argument("--dt", type=_positive_float, default=1e-4, help="Euler step [s] (default 1e-4)")
    h.add_argument("--json", action="store_true", help="print the comparison as JSON")

    e = sub.add_parser("envelope", help="the forklift across a speed/load profile within one run: fixed vs "
                                         "scheduled designs, and the schedule's certificate (theory §6.2)")
    e.add_argument("--scenario", default="S1", metavar="S1..S8", help="paper scenario: faults, reference, horizon "
                   "(default S1)")
    e.add_argument("--speed", default="0:1.5,10:4", metavar="T:V,...",
                   help="speed profile [s:m/s], linear between knots (default 0:1.5,10:4)")
    e.add_argument("--load", default="0:0,12:3500", metavar="T:KG,...",
                   help="cargo profile [s:kg] (default 0:0,12:3500)")
    e.add_argument("--period", type=_positive_float, default=0.01, help="scheduling period [s] (default 0.01)")
    e.add_argument("--fixed-at", metavar="V,KG", help="operating point of the fixed designs (default the profile's start)")
    e.add_argument("--dt", type=_positive_float, default=1e-3, help="step [s] (default 1e-3)")
    e.add_argument("--json", action="store_true", help="print the study as JSON")

    _add_calibrate_parser(sub)
    _add_campaign_parser(sub)
    return p


def _add_calibrate_parser(sub) -> None:
    """``calibrate --logs LOG ... | --campaign SPEC``: the detection threshold calibrated on healthy data."""
    from .io.field import DEFAULT_SEGMENT_S

    ca = sub.add_parser("calibrate", help="calibrate the detection threshold on healthy logs or a campaign's "
                                          "healthy runs (theory §4.14) and write it as JSON")
    src = ca.add_mutually_exclusive_group(required=True)
    src.add_argument("--logs", type=Path, nargs="+", metavar="LOG",
                     help="healthy logs (no sensor fault anywhere), read and designed for as diagnose does")
    src.add_argument("--campaign", type=Path, metavar="SPEC.toml", help="a campaign spec with a [calibration] table")
    ca.add_argument("--out", type=_out_file, required=True, help="the calibration file to write (JSON)")
    des = ca.add_mutually_exclusive_group()
    des.add_argument("--config", type=Path, help="with --logs: the scenario file diagnose will use (plant, monitored "
                                                 "set, observer options, theta)")
    des.add_argument("--plant", type=Path, help="with --logs: plant file (no output disturbance assumed)")
    ca.add_argument("--monitored", help="with --logs: comma-separated monitored sensors")
    ca.add_argument("--signals", type=Path, metavar="MAP.toml",
                    help="with --logs: the signal map the logs are read through (without it: CSV logs t, y_<sensor>, "
                         "u_<input>)")
    ca.add_argument("--dbc", type=Path, help="with --signals: DBC of CAN logs (default: the map's)")
    ca.add_argument("--format", choices=tuple(LOG_FORMATS),
                    help="with --signals: log format (default: from the suffix)")
    ca.add_argument("--dt", type=_positive_float, help="with --signals: observer step [s] (as diagnose --dt)")
    ca.add_argument("--timeout", type=_positive_float, metavar="S", help="with --signals: dropout timeout [s]")
    ca.add_argument("--input-hold", choices=("zoh", "foh"), default=None,
                    help="with --logs: as diagnose --input-hold (default zoh)")
    ca.add_argument("--segment", type=_positive_float, default=None, metavar="S",
                    help=f"with --logs: length of a calibration segment [s] (default {DEFAULT_SEGMENT_S:g}; a shorter "
                         "tail of a log is dropped)")
    ca.add_argument("--alpha", type=_positive_float, default=None,
                    help="with --logs: stated false-alarm probability per segment, in (0, 1) (default 0.01)")
    ca.add_argument("--mode", choices=("pac", "marginal"), default=None,
                    help="with --logs: 'pac' (default: P(false-alarm rate > alpha) <= delta) or 'marginal' "
                         "(on average <= alpha)")
    ca.add_argument("--delta", type=_positive_float, default=None, help="with --logs --mode pac: the PAC level "
                                                                          "(default 0.05)")
    ca.add_argument("--threads", type=int, metavar="N", help="with --campaign: engine threads (default: all cores)")


def _add_campaign_parser(sub) -> None:
    """``campaign run`` / ``campaign report``."""
    cp = sub.add_parser("campaign", help="Monte Carlo robustness campaigns (run, resume, report)")
    csub = cp.add_subparsers(dest="campaign_command", required=True, parser_class=_Parser)
    cr = csub.add_parser("run", help="run a campaign spec (TOML) into --out; --resume completes an interrupted one")
    cr.add_argument("spec", type=Path, nargs="?", help="campaign spec (see examples/campaign_*.toml); with "
                                                       "--resume it defaults to the one stored in --out")
    cr.add_argument("--out", type=_out_dir, required=True, help="campaign directory (manifest + Parquet chunks)")
    cr.add_argument("--resume", action="store_true", help="complete the campaign in --out (no lost or duplicated run)")
    cr.add_argument("--scheduler", metavar="ADDRESS", help="run the chunks on this Dask scheduler (tcp://host:8786)")
    cr.add_argument("--chunk-size", type=int, metavar="N", help="runs per chunk file (default from the spec; no "
                                                                 "effect on the results)")
    cr.add_argument("--threads", type=int, metavar="N", help="engine threads (default: all cores)")
    cr.add_argument("--max-chunks", type=int, metavar="N", help="stop after N chunks (resumable)")
    cr.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    cr.add_argument("--report", action="store_true", help="write the HTML report when the campaign is complete")
    cg = csub.add_parser("report", help="summary.json and a self-contained report.html of a campaign directory")
    cg.add_argument("dir", type=Path, help="campaign directory")
    cg.add_argument("--html", type=Path, help="HTML output (default DIR/report.html)")
    cg.add_argument("--json", action="store_true", help="print summary.json to stdout")


def _plant_and_monitored(args):
    """(plant, monitored, scenario or None) from --config / --plant / --monitored (default: paper)."""
    from .io.config import load_config, load_plant_file
    from .paper.scenarios import paper_scenario

    scn = None
    if getattr(args, "plant", None) is not None:
        plant, mon = load_plant_file(args.plant)
    elif getattr(args, "literature", None) is not None:
        from .models.literature import LITERATURE_PLANTS

        plant = LITERATURE_PLANTS[args.literature]()
        mon = (plant.sensor_names[0],)
    else:
        scn = load_config(args.config) if args.config else paper_scenario("S1")
        plant, mon = scn.plant, scn.monitored
    if args.monitored is not None:
        mon = tuple(s.strip() for s in args.monitored.split(","))
        if not any(mon):
            raise ParameterError(f"no monitored sensors: --monitored {args.monitored!r} names none (give "
                                 "comma-separated sensor names, or leave it out for the file's)")
        if not all(mon):
            raise ParameterError(f"--monitored must be comma-separated sensor names, got {args.monitored!r} "
                                 "(an empty name)")
    if not mon:
        raise ParameterError("no monitored sensors: give --monitored or a non-empty 'monitored' list in the file")
    return plant, mon, scn


def _cmd_reproduce(args) -> int:
    from .design.observer import observer_options
    from .comparison import metrics_document
    from .paper.reproduce import paper_metrics_table, reproduce
    from .io.results import write_metrics_json

    names = args.scenario or ["all"]
    cases = reproduce(names, dt=args.dt, physical=args.physical, uncertainty=not args.no_uncertainty,
                      observer_options=observer_options(args.observer_preset), engine=args.engine,
                      discretisation=args.discretisation)
    return _write(cases, args, dt=args.dt, table=paper_metrics_table, doc=metrics_document, write=write_metrics_json)


def _write(cases, args, *, dt, table, doc, write) -> int:
    document = doc(cases, dt=dt)
    path = write(document, args.out)
    if not args.no_figures:
        from .plots.figures import save_case_figures

        for case in cases.values():
            save_case_figures(case, args.out)
    if getattr(args, "json", False):
        print(json.dumps(document, indent=2))
    else:
        print(table(cases))
        print(f"\nmetrics: {path}" + ("" if args.no_figures else f"; figures: {args.out}/*.png"))
    return 0


def _cmd_simulate(args) -> int:
    from .comparison import metrics_document, metrics_table, run_case
    from .io.config import load_config
    from .io.results import write_case_outputs, write_metrics_json

    scn = load_config(args.config)
    if scn.sized:
        from .sizing import describe_sized

        print(f"scenario {scn.name}: left out of the file and sized to the plant: {describe_sized(dict(scn.sized))}")
    if args.log_every is not None and args.log_every < 1:
        raise ParameterError(f"--log-every must be >= 1, got {args.log_every}")
    every = args.log_every if args.log_every is not None else max(1, int(round(1e-3 / scn.dt)))
    case = run_case(scn, plot_every=every, engine=args.engine)
    cases = {scn.name: case}
    write_case_outputs(case, args.out, csv=args.csv)
    code = _write(cases, args, dt=scn.dt, table=metrics_table, doc=metrics_document, write=write_metrics_json)
    if scn.calibration is not None:
        from .io.field import calibration_summary

        print(calibration_summary({"statement": scn.calibration.statement(),
                                   "warnings": scn.calibration.check_range(dt=[scn.dt])}))
    return code


def _cmd_codegen(args) -> int:
    from .codegen import generate_c, inspect_build
    from .design.observer import design_observer
    from .sim.simulate import designs_for_scenario

    if args.config is not None and args.dt is not None:
        raise ParameterError("--dt applies to --plant: a --config scenario is generated at its own dt")
    if args.plant is not None and args.reference == "table":
        raise ParameterError("--reference table compiles a scenario's reference steps in: it needs --config (a plant "
                             "file has none)")
    plant, mon, scn = _plant_and_monitored(args)
    real = "float" if args.float == "single" else "double"
    if scn is not None:
        scn = scn.replace(monitored=mon)
        obs, ctrl = designs_for_scenario(scn)
        proj = generate_c(obs, ctrl, theta=scn.theta, reference=scn.reference if args.reference == "table" else (),
                          discretisation=scn.discretisation, real=real, reference_source=args.reference,
                          description=f"scenario {args.config}, reference from the {args.reference}")
    else:
        obs = design_observer(plant, mon, dt=1e-3 if args.dt is None else args.dt)   # sized to the plant (§4.7)
        proj = generate_c(obs, None, real=real, reference_source=args.reference,
                          description=f"plant {args.plant}, default observer")
    out = proj.write(args.out)
    summary = {"out": str(out), "files": sorted(proj.files), "real": real, "reference": proj.reference,
               "dt": proj.dt, "dims": proj.dims,
               "sensors": list(proj.sensors), "monitored": list(proj.monitored), "observer_only": proj.observer_only}
    if args.build:
        summary["build"] = inspect_build(out)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"wrote {', '.join(summary['files'])} to {out} ({real}; n={proj.dims['n']}, m={proj.dims['m']}, "
              f"p={proj.dims['p']}, monitored {', '.join(proj.monitored)}; dt = {proj.dt:g} s)")
        print(f"  build: make -C {out}    run: {out}/ftc_main < log.csv > out.csv")
        if args.build:
            b = summary["build"]
            print(f"  compiled with {b['compiler']}: {' '.join(b['flags'])}")
            print(f"  stack per call: " + ", ".join(f"{k} {v} B" for k, v in b["stack_bytes"].items()))
            print(f"  undefined symbols of ftc.o: {', '.join(b['undefined']) or 'none'}; heap calls: "
                  f"{', '.join(b['heap']) or 'none'}")
    return 0


def _cmd_design(args) -> int:
    from .design.controller import controller_for_loop
    from .design.observer import design_observer
    from .design.thresholds import UncertaintySet
    from .sim.simulate import designs_for_scenario

    if args.plant is None and args.literature is None and args.dt is not None:
        raise ParameterError("--dt applies to --plant and --literature: the scenario (--config, default the paper's "
                             "S1) is designed at its own dt")
    if args.alpha is not None and not args.compare:
        raise ParameterError("--alpha is the decay rate of Algorithm B in the comparison: it needs --compare")
    if args.dA_radius is None:
        given = [o for o, v in (("--dB-radius", args.dB_radius), ("--noise-sd", args.noise_sd)) if v is not None]
        if given:
            many = len(given) > 1
            raise ParameterError(f"{', '.join(given)} {'bound' if many else 'bounds'} the uncertainty set of the "
                                 f"adaptive threshold: {'they need' if many else 'it needs'} --dA-radius")
    dt = 1e-4 if args.dt is None else args.dt
    plant, mon, scn = _plant_and_monitored(args)
    unc = None if args.dA_radius is None else UncertaintySet(dA_radius=args.dA_radius, dB_radius=args.dB_radius or 0.0,
                                                             noise_sd=args.noise_sd or 0.0)
    extra = {} if args.gain_synthesis is None else {"gain_synthesis": args.gain_synthesis}
    if args.robust_input_weight is not None:
        extra["robust_input_weight"] = args.robust_input_weight
    if unc is not None:        # designed for the stated model error: the threshold, the robust gain where the
        extra["uncertainty"] = unc                   # placed gain's bound fails (§4.8, §4.9), the controller (§5.10)
    if scn is not None:                              # the scenario's designs, the command line's options over its own
        obs, ctrl = designs_for_scenario(scn.replace(monitored=mon), observer_options=extra, calibrate=False)
    else:
        obs, ctrl = design_observer(plant, mon, dt=dt, **extra), None  # sized to the plant (theory §4.7)
    reports = [obs.report] + ([obs.parity.report] if obs.parity is not None else [])   # theory §4.12
    if ctrl is not None:
        reports.append(ctrl.report)
    elif scn is None and plant.n_inputs > 0:
        from .errors import DesignError

        def default_controller(**kw):                # x_c = x_hat: the observer-controller loop checked (§5.8)
            return controller_for_loop(plant, observer=obs, monitored=mon, dt=dt, uncertainty=unc, **kw)
        try:          # the default design (the faulty-loop search where pole placement fails, theory §5.9)
            reports.append(default_controller().report)
        except DesignError:                          # report the failing checks instead of stopping
            reports.append(default_controller(check_faulty_loops=False).report)
    if args.compare:
        from .design.lmi import compare_observer_designs

        opts = dict(scn.observer_options) if scn is not None else {}
        opts.pop("method", None)
        reports.append(compare_observer_designs(plant, mon, dt=scn.dt if scn is not None else dt,
                                                alpha=2.0 if args.alpha is None else args.alpha, **opts))
    if unc is not None:
        from .design.thresholds import design_threshold

        reports.append((obs.threshold if obs.threshold is not None else design_threshold(obs, unc)).report)
    _print_reports(reports, args.json)
    return 0


def _print_reports(reports, as_json: bool) -> None:
    if as_json:
        print(json.dumps([r.to_dict() for r in reports], indent=2))
    else:
        print("\n\n".join(r.to_text() for r in reports))


def _cmd_check(args) -> int:
    from .design.checks import check_existence, check_per_sensor_module

    plant, mon, scn = _plant_and_monitored(args)
    a_f = (scn.observer_options.get("a_f", 10.0) if scn is not None else 10.0)
    reports = [check_existence(plant, mon, a_f=a_f)]
    if args.per_sensor:
        reports += [check_per_sensor_module(plant, s, a_f=a_f) for s in mon]
    _print_reports(reports, args.json)
    return 0 if reports[0].passed else 1


def _cmd_diagnose(args) -> int:
    from .io.config import load_log_csv
    from .sim.diagnose import design_for_log, diagnose, log_design_json

    if args.kalman_ref is not None and not args.kalman:
        raise ParameterError("--kalman-ref scales the Kalman bias filter's process noise: it needs --kalman")
    if args.no_figures and (args.signals is None or args.out is None):
        raise ParameterError("--no-figures skips the figures diagnose --signals --out writes: it does nothing without "
                             "both")
    plant, mon, scn = _plant_and_monitored(args)
    if args.signals is not None:
        if args.kalman or args.cusum or args.parity:
            raise ParameterError("--kalman, --cusum and --parity run on CSV logs (without --signals) for now")
        return _diagnose_field_log(args, plant, mon, scn)
    given = [o for o, v in (("--dbc", args.dbc), ("--format", args.format), ("--dt", args.dt),
                            ("--timeout", args.timeout), ("--order-tolerance", args.order_tolerance),
                            ("--strict-order", args.strict_order or None)) if v is not None]
    if given:
        raise ParameterError(f"{', '.join(given)} need --signals MAP.toml (a field log read through a signal map)")
    from .io.field import apply_calibration, load_calibration, log_descriptors

    calibration = load_calibration(_calibration_arg(args, scn))     # a bad file fails before the design
    t, y, u = load_log_csv(args.log, plant)
    dt = float(t[1] - t[0])
    opts = scn.observer_options if scn is not None else {}
    obs, design_info = design_for_log(plant, mon, dt=dt, observer_options=opts, y=y, u=u,   # for the log (§4.13)
                                      loop_dt=scn.dt if scn is not None else None,
                                      theta=scn.theta if scn is not None else None,
                                      discretisation=scn.discretisation if scn is not None else "zoh")
    obs, cal = apply_calibration(obs, calibration, descriptors=log_descriptors(
        plant, obs.monitored_names, dt=dt, y=y, u=u, noise_sd=design_info["noise_sd"]))
    res = diagnose(obs, y, u, theta=scn.theta if scn is not None else None, t0=float(t[0]),
                   discretisation=scn.discretisation if scn is not None else "zoh", input_hold=args.input_hold)
    from .io.field import known_disturbance, sensor_verdicts, typed_events

    events = typed_events(res, y, plant.sensor_names,
                          known_disturbance(plant, scn.theta if scn is not None else None, res.t, obs.theta_mode))
    verdict = {"log": str(args.log), "dt": dt, "samples": int(t.size),
               "flags": {s: (None if not np.isfinite(ft) else float(ft)) for s, ft in zip(res.sensors, res.flag_times)},
               "faulty": res.faulty(), "events": events, "verdicts": sensor_verdicts(res.sensors, events),
               "timeline": res.rule.to_dict(),
               "max_abs_fhat": {s: float(np.nanmax(np.abs(res.f_hat[:, j]))) for j, s in enumerate(res.sensors)},
               "design": log_design_json(design_info), "calibration": cal}
    if args.kalman:
        from .design.kalman import design_kalman_diagnoser
        from .sim.diagnosers import run_kalman

        kd = design_kalman_diagnoser(plant, mon, dt=dt, uncertainty=opts.get("uncertainty"), J=obs.J, T_d=obs.T_d,
                                     x_ref=args.kalman_ref or 1.0, u_ref=args.kalman_ref or 1.0)
        kr = run_kalman(kd, y, u, t0=float(t[0]), theta=scn.theta if scn is not None else None)
        verdict["kalman"] = {"flags": {s: (None if not np.isfinite(ft) else float(ft))
                                       for s, ft in zip(kd.monitored_names, kr.flag_times)},
                             "thresholds": {s: float(h) for s, h in zip(kd.monitored_names, kd.h)},
                             "max_abs_b": {s: float(np.nanmax(np.abs(kr.b_hat[:, j])))
                                           for j, s in enumerate(kd.monitored_names)}}
    if args.cusum:
        from .design.decisions import design_cusum
        from .sim.diagnosers import run_cusum

        if obs.threshold is None:
            raise ParameterError("--cusum needs the uncertainty-aware threshold (theory §4.8): give [observer] "
                                 "uncertainty = {...} in --config")
        cd = design_cusum(obs, dt=dt)
        cr = run_cusum(cd, res.f_hat, res.J, t0=float(t[0]), missing=np.isnan(y[:, list(obs.monitored)]))
        verdict["cusum"] = {"alarm": None if not np.isfinite(cr.alarm_time) else float(cr.alarm_time),
                            "isolated": None if cr.isolated < 0 else cd.monitored[cr.isolated],
                            "h": float(cd.h), "arl0_s": float(cd.arl0),
                            "max_g": {s: float(np.nanmax(cr.g[:, j])) for j, s in enumerate(cd.monitored)}}
    if args.parity:
        from .design.parity import design_parity
        from .sim.diagnosers import run_parity

        pd_ = design_parity(plant, mon, dt=dt, uncertainty=opts.get("uncertainty"), J=obs.J, T_d=obs.T_d)
        pr = run_parity(pd_, y, u, t0=float(t[0]), theta=scn.theta if scn is not None else None)
        names = [plant.sensor_names[i] for i in pd_.monitored]
        verdict["parity"] = {"flags": {names[c]: (None if not np.isfinite(pr.flag_times[c]) else
                                                  float(pr.flag_times[c])) for c in pd_.channels},
                             "thresholds": {names[c]: float(pd_.h[c]) for c in pd_.channels},
                             "max_abs_fhat": {names[c]: float(np.nanmax(np.abs(pr.f_hat[:, c]))) for c in pd_.channels},
                             "without_relation": [names[c] for c in range(len(names)) if c not in pd_.channels]}
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        res.to_dataframe().to_csv(args.out / "diagnosis.csv")
    if args.json:
        print(json.dumps(verdict, indent=2))
    else:
        _print_verdicts(verdict, res.sensors, events)
        for on, key, title, stat, peak in ((args.kalman, "kalman", "Kalman bias filter (theory §4.10)", "|b|",
                                             "max_abs_b"),
                                            (args.parity, "parity", "exact parity relations (theory §4.12)",
                                             "|f_hat|", "max_abs_fhat")):
            if not on:
                continue
            print(f"{title}:")
            v = verdict[key]
            for s in v["flags"]:
                ft = v["flags"][s]
                print(f"{s:>12}: " + (f"FAULT flagged at {ft:.4f} s" if ft is not None else "healthy") +
                      f"  (max {stat} = {v[peak][s]:.4g}, threshold {v['thresholds'][s]:.4g})")
        if args.parity:
            pv = verdict["parity"]
            if pv["without_relation"]:
                print(f"{'':>12}  no exact relation for {', '.join(pv['without_relation'])} (the observer's flags above)")
        if args.cusum:
            cv = verdict["cusum"]
            print(f"CUSUM on r = |f_hat| / J (theory §4.11; h = {cv['h']:.3g}, ARL0 {cv['arl0_s']:.3g} s): " +
                  (f"FAULT on {cv['isolated']} at {cv['alarm']:.4f} s" if cv["alarm"] is not None else "no alarm"))
    return 0


def _diagnose_field_log(args, plant, mon, scn) -> int:
    """diagnose --signals: any log format through a signal map (forklift_ftc.io.field.diagnose_log)."""
    from .io.field import diagnose_log

    res = diagnose_log(args.log, args.signals, plant=plant, monitored=mon,
                       theta=scn.theta if scn is not None else None,
                       observer_options=dict(scn.observer_options) if scn is not None else None,
                       discretisation=scn.discretisation if scn is not None else "zoh", dbc=args.dbc,
                       format=args.format, dt=args.dt, timeout=args.timeout,
                       strict_order=True if args.strict_order else None, order_tolerance=args.order_tolerance,
                       input_hold=args.input_hold, calibration=_calibration_arg(args, scn))
    verdict = res.to_dict()
    if args.out is not None:
        res.write(args.out, figures=not args.no_figures)
    if args.json:
        print(json.dumps(verdict, indent=2))
        return 0
    _print_verdicts(verdict, res.diagnosis.sensors, res.events)
    print(res.report.summary())
    return 0


def _calibration_arg(args, scn):
    """--calibration FILE, else the --config scenario's [detection] calibration, else None."""
    if getattr(args, "calibration", None) is not None:
        return args.calibration
    return None if scn is None else scn.calibration


def _print_verdicts(verdict, sensors, events) -> None:
    """The summary of a diagnosis: per monitored sensor its verdict line (the event timeline,
    theory §4.6.1) with the latched flag, then one line per event, then the log's design (§4.13)."""
    for s in sensors:
        ft = verdict["flags"][s]
        body = verdict["verdicts"][s].split(": ", 1)[1]
        print(f"{s:>12}: {body}  (" + (f"flag latched at {ft:.4f} s, " if ft is not None else "")
              + f"max |f_hat| = {verdict['max_abs_fhat'][s]:.4g})")
    for e in events:
        g = e["type_guess"]
        par = ", ".join(f"{k} = {v:.4g}" for k, v in g["parameters"].items())
        span = f"from {e['onset_s']:.4f} s" if e["end_s"] is None else f"{e['onset_s']:.4f}-{e['end_s']:.4f} s"
        print(f"event: {e['sensor']} {span} ({e['cause']}); type guess {e['type']}"
              + (f" ({par}" + (f", nRMSE {g['nrmse']:.3g}" if g["nrmse"] is not None else "") + ")" if par else ""))
    if verdict.get("design") is not None:
        from .sim.diagnose import log_design_summary

        print(log_design_summary(verdict["design"]))
    if verdict.get("calibration") is not None:
        from .io.field import calibration_summary

        print(calibration_summary(verdict["calibration"]))


def _cmd_monitor(args) -> int:
    """monitor: forklift_ftc.io.live.Monitor on a python-can bus until --duration or SIGINT/SIGTERM;
    JSON lines (one per sample) then the summary as the last line on stdout, one line on stderr."""
    import signal

    from .io.live import Monitor, open_bus

    if args.every < 1:
        raise ParameterError(f"--every must be >= 1, got {args.every}")
    if args.no_lines and args.every != 1:
        raise ParameterError(f"--every {args.every} sets how often a JSON line is printed: it does nothing with "
                             "--no-lines")
    plant, mon, scn = _plant_and_monitored(args)
    scenario = scn if args.config is not None else None
    bus = open_bus(args.interface, args.channel)
    try:
        monitor = Monitor(bus, args.signals, dbc=args.dbc, diag_dbc=args.diag_dbc, dt=args.dt, scenario=scenario,
                          plant=plant if args.plant is not None else None, monitored=mon,
                          theta=scn.theta if scn is not None else None, ftc=args.ftc, timeout=args.timeout,
                          lag=args.lag, every=args.every, lines=None if args.no_lines else sys.stdout,
                          calibration=_calibration_arg(args, scenario))
        saved = {}

        def stop(signum, frame):
            monitor.request_stop()
            monitor.stopped_by = signal.Signals(signum).name

        for sig in (signal.SIGINT, signal.SIGTERM):
            saved[sig] = signal.signal(sig, stop)
        try:
            print(f"forklift-ftc monitor: listening on {args.interface} {args.channel} (dt = {monitor.dt:g} s)",
                  file=sys.stderr, flush=True)
            if monitor.calibration is not None:
                from .io.field import calibration_summary

                print(f"forklift-ftc monitor: {calibration_summary(monitor.calibration)}", file=sys.stderr, flush=True)
            summary = monitor.run(args.duration)
        finally:
            for sig, h in saved.items():
                signal.signal(sig, h)
    finally:
        bus.shutdown()
    print(json.dumps({"summary": summary}), flush=True)
    print(monitor.summary_text(), file=sys.stderr)
    return 0


def _cmd_isolate(args) -> int:
    from .paper.isolation import isolation_study

    study = isolation_study(dt=args.dt)
    if args.json:
        print(study.to_dataframe().reset_index().to_json(orient="records", indent=2))
    else:
        print(study.to_text())
    return 0


def _cmd_schedule(args) -> int:
    from .paper.scheduling import compare_fixed_vs_scheduled

    comp = compare_fixed_vs_scheduled(scenarios=tuple(args.scenario or ("S1", "S2", "S3")),
                                      speeds=tuple(args.speed or (1.5, 4.0)), load_kg=args.load, dt=args.dt)
    print(json.dumps(comp.to_dict(), indent=2) if args.json else comp.table())
    return 0


def _cmd_envelope(args) -> int:
    from .forklift.envelope import envelope_study
    from .paper.scenarios import paper_scenario
    from .sim.envelope import OperatingProfile

    profile = OperatingProfile.parse({"v": args.speed, "load_kg": args.load})
    fixed = None
    if args.fixed_at is not None:
        try:
            v, kg = (float(x) for x in args.fixed_at.split(","))
        except ValueError:
            raise ParameterError(f"--fixed-at must be 'V,KG' (m/s, kg), got {args.fixed_at!r}") from None
        fixed = {"v": v, "load_kg": kg}
    study = envelope_study(paper_scenario(args.scenario, dt=args.dt), profile, fixed_point=fixed, period=args.period)
    print(json.dumps(study.to_dict(), indent=2) if args.json else study.table())
    return 0


def _cmd_calibrate(args) -> int:
    """calibrate: forklift_ftc.io.field.calibrate_logs (--logs) or
    forklift_ftc.campaign.calibrate.calibrate_campaign (--campaign); prints the statement, writes --out."""
    if args.campaign is not None:
        given = [o for o, v in (("--config", args.config), ("--plant", args.plant), ("--monitored", args.monitored),
                                ("--signals", args.signals), ("--dbc", args.dbc), ("--format", args.format),
                                ("--dt", args.dt), ("--timeout", args.timeout), ("--input-hold", args.input_hold),
                                ("--segment", args.segment), ("--alpha", args.alpha), ("--mode", args.mode),
                                ("--delta", args.delta)) if v is not None]
        if given:
            raise ParameterError(f"{', '.join(given)} {'apply' if len(given) > 1 else 'applies'} to --logs; a "
                                 "campaign's [calibration] table says what it calibrates")
        if args.threads is not None and args.threads < 1:
            raise ParameterError(f"--threads must be >= 1, got {args.threads}")
        from .campaign import load_campaign_spec

        try:
            from .campaign.calibrate import calibrate_campaign
        except ModuleNotFoundError as exc:
            if exc.name != "forklift_ftc.campaign.calibrate":
                raise
            raise ParameterError("calibrate --campaign needs forklift_ftc.campaign.calibrate, which this installation "
                                 "lacks") from None
        cal = calibrate_campaign(load_campaign_spec(args.campaign), threads=args.threads, progress=True,
                                 stream=sys.stderr)
    else:
        if args.threads is not None:
            raise ParameterError("--threads applies to --campaign")
        if args.signals is None:
            given = [o for o, v in (("--dbc", args.dbc), ("--format", args.format), ("--dt", args.dt),
                                    ("--timeout", args.timeout)) if v is not None]
            if given:
                raise ParameterError(f"{', '.join(given)} {'need' if len(given) > 1 else 'needs'} --signals MAP.toml "
                                     "(logs read through a signal map): a CSV log of the plain layout is read as it is")
        for opt, v in (("--alpha", args.alpha), ("--delta", args.delta)):     # > 0 already (_positive_float)
            if v is not None and not v < 1.0:
                raise ParameterError(f"{opt} must lie in (0, 1), got {v:g}")
        from .io.field import calibrate_logs

        plant, mon, scn = _plant_and_monitored(args)
        if args.delta is not None and args.mode == "marginal":
            raise ParameterError("--delta is the PAC level of --mode pac; --mode marginal has none")
        from .io.field import DEFAULT_SEGMENT_S

        kw = dict(segment_s=DEFAULT_SEGMENT_S if args.segment is None else args.segment,
                  alpha=0.01 if args.alpha is None else args.alpha, mode=args.mode or "pac",
                  delta=0.05 if args.delta is None else args.delta, input_hold=args.input_hold or "zoh",
                  dbc=args.dbc, format=args.format, dt=args.dt, timeout=args.timeout)
        if args.signals is not None:        # as diagnose --signals (_diagnose_field_log) designs for the log
            cal = calibrate_logs(args.logs, args.signals, plant=plant, monitored=mon,
                                 theta=scn.theta if scn is not None else None,
                                 observer_options=dict(scn.observer_options) if scn is not None else None,
                                 discretisation=scn.discretisation if scn is not None else "zoh", **kw)
        else:                               # as diagnose --log FILE.csv (_cmd_diagnose) designs for the log
            cal = calibrate_logs(args.logs, None, scenario=scn, plant=plant, monitored=mon,
                                 theta=scn.theta if scn is not None else None, **kw)
    cal.to_json(args.out)
    print(cal.statement())
    if cal.source:
        print(f"from {cal.source}")
    print(f"calibration: {args.out}")
    return 0


def _cmd_campaign(args) -> int:
    if args.campaign_command == "report":
        return _campaign_report(args.dir, args.html, args.json)
    from .campaign import load_campaign_spec, run_campaign

    spec_path, base_dir = args.spec, None
    if spec_path is None:
        if not args.resume:
            raise ParameterError("campaign run needs a SPEC file (or --resume with --out holding a campaign)")
        spec_path = args.out / "campaign.toml"
        if not spec_path.exists():
            raise ParameterError(f"{args.out} holds no campaign.toml to resume from; give the SPEC file")
        from .campaign import CampaignStore

        base_dir = CampaignStore.read(args.out).manifest.get("spec_dir")   # its relative paths' folder
    for name in ("chunk_size", "threads", "max_chunks"):
        v = getattr(args, name)
        if v is not None and v < (0 if name == "max_chunks" else 1):
            raise ParameterError(f"--{name.replace('_', '-')} must be >= {0 if name == 'max_chunks' else 1}, got {v}")
    spec = load_campaign_spec(spec_path, base_dir=base_dir)
    if spec.sized:
        from .sizing import describe_sized

        print(f"campaign {spec.name}: left out of the spec and sized to the plant: {describe_sized(spec.sized)}")
        for note in spec.sizing_notes:
            print(f"note: {note}")
    try:
        store = run_campaign(spec, args.out, resume=args.resume, scheduler=args.scheduler, threads=args.threads,
                             chunk_size=args.chunk_size, progress=not args.no_progress,
                             spec_text=spec_path.read_text(encoding="utf-8"), max_chunks=args.max_chunks)
    except KeyboardInterrupt:
        print(f"forklift-ftc campaign run: interrupted; complete it with --resume --out {args.out}", file=sys.stderr)
        return 130
    done, total = store.runs_done(), store.n_runs
    print(f"campaign {spec.name}: {done}/{total} runs in {args.out}" +
          ("" if done == total else " (incomplete: rerun with --resume)"))
    for role, notes in (store.manifest.get("designs") or {}).items():     # the designs' verdicts (theory §5.10)
        verdict = notes.get("controller for the stated model error", "")
        if verdict and "not guaranteed" in verdict:
            print(f"note: {role}: {verdict}")
    if args.report and done == total:
        return _campaign_report(args.out, None, False)
    return 0


def _campaign_report(root, html_path, as_json: bool) -> int:
    from .campaign.report import write_report

    path = write_report(root, html_path)
    summary = json.loads((Path(root) / "summary.json").read_text(encoding="utf-8"))
    if as_json:
        print(json.dumps(summary, indent=1))
        return 0
    det = summary.get("detection")
    if det:
        def fmt(r):
            if not r or not r.get("n"):
                return "n/a"
            return f"{100 * r['p']:.2f}% [{100 * r['lo']:.2f}, {100 * r['hi']:.2f}] ({r['k']}/{r['n']})"
        d = det["detection_delay"]
        print(f"runs {summary['runs_done']}/{summary['runs_planned']}, primary {summary['primary']}")
        print(f"  false-alarm rate      {fmt(det['far'])}")
        print(f"  missed-detection rate {fmt(det['mdr'])}")
        print(f"  isolation accuracy    {fmt(det['isolation_accuracy'])}")
        if "pd_detectable" in det:
            print(f"  Pd, detectable faults {fmt(det['pd_detectable'])}")
        if d.get("n"):
            print(f"  median delay          {d['median']:.4g} s [{d['lo']:.4g}, {d['hi']:.4g}] (n={d['n']})")
        da = det.get("detection_delay_abrupt_2x", {})
        if da.get("n"):
            print(f"  median delay, abrupt faults >= 2x their minimum detectable size "
                  f"{da['median']:.4g} s [{da['lo']:.4g}, {da['hi']:.4g}] (n={da['n']})")
        by = summary.get("by_diagnoser") or {}
        if len(by) > 1:
            print(f"diagnosers on the same draws ({summary['primary']} runs; FAR / MDR / isolation / Pd detectable "
                  "/ median delay):")
            for name, b in by.items():
                dd = b["detection"]
                md = dd["detection_delay"]
                print(f"  {name:9s} {fmt(dd['far'])} / {fmt(dd['mdr'])} / {fmt(dd['isolation_accuracy'])} / "
                      f"{fmt(dd.get('pd_detectable'))} / " + (f"{md['median']:.4g} s" if md.get("n") else "n/a"))
    print(f"report: {path}")
    return 0


COMMANDS = {"codegen": _cmd_codegen, "reproduce": _cmd_reproduce, "isolate": _cmd_isolate, "schedule": _cmd_schedule,
            "envelope": _cmd_envelope, "simulate": _cmd_simulate, "design": _cmd_design, "check": _cmd_check,
            "diagnose": _cmd_diagnose, "monitor": _cmd_monitor, "campaign": _cmd_campaign, "calibrate": _cmd_calibrate}


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad input or infeasible design)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:          # argparse: --help (0) or a usage error (2), already printed
        return int(exc.code or 0)
    try:
        return COMMANDS[args.command](args)
    except ForkliftFTCError as exc:
        msg = " ".join(str(exc).split())
        cfg = getattr(args, "config", None)
        if cfg is not None and not msg.startswith(str(cfg)):
            msg = f"{cfg}: {msg}"       # design-time errors of a config file name the file
        print(f"forklift-ftc {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"forklift-ftc {args.command}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
              file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
