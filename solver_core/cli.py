"""`trifocal` command line."""

import argparse
import json
import math
import os
import sys
import time

# `trifocal serve` runs this module in place of the CLI (by name: no import).
SERVE_MODULE = "service.serve"

# Exit statuses, one meaning each (README "Command line", trifocal --help).
EXIT_OK = 0
EXIT_INCOMPLETE = 1  # the solve or job ended without its answer; a verify failed
EXIT_INPUT = 2  # usage error or invalid input (argparse's own code too)
EXIT_SERVICE = 3  # the service refused the request or could not be reached
EXIT_TIMEOUT = 4  # wait --timeout passed before the job ended
EXIT_UNAVAILABLE = 5  # an optional extra is missing (trifocal plot without matplotlib)
EXIT_PIPE = 141  # stdout was closed early (| head): 128 + SIGPIPE, as cat or yes
EXIT_CODES = f"""\
exit status:
  {EXIT_OK}    success (a solve: status complete, or partial for --method anchor; an
       estimation: status ok)
  {EXIT_INCOMPLETE}    the solve or job ended without its answer (no_solution, failed, time
       limit, cancelled), or a verify / degrees check failed
  {EXIT_INPUT}    usage error or invalid input (each error on stderr)
  {EXIT_SERVICE}    submit/wait: the service refused the request or could not be reached
  {EXIT_TIMEOUT}    wait: --timeout passed before the job ended
  {EXIT_UNAVAILABLE}    plot: matplotlib is not installed (pip install 'trifocal[plot]')
  {EXIT_PIPE}  stdout was closed early (e.g. | head): the output stops, no traceback
"""
DEFAULT_URL = "http://127.0.0.1:8000"  # what trifocal serve listens on
# witness --component: a non-physical subvariety of Prop. 23 instead of T_cal (the
# names of solver_core.components.COMPONENTS, spelled out so that --help imports no numba)
COMPONENT_NAMES = ("01", "10", "00")
COMPONENT_HELP = ("a non-physical subvariety (Prop. 23) instead of T_cal: 01 = T^{0,1} "
                  "(q2·q2 = 0), 10 = T^{1,0} (q3·q3 = 0), 00 = T^{0,0} (both)")


def _witness_build(args):
    from tqdm import tqdm

    if args.component:
        from functools import partial

        from .components import COMPONENTS, build_component

        default_out = COMPONENTS[args.component].path
        build = partial(build_component, args.component)
    else:
        from .witness_set import DEFAULT_PATH as default_out
        from .witness_set import build_witness_set as build

    bar = tqdm(desc="monodromy", unit=" paths", disable=args.quiet, file=sys.stderr)

    def progress(points, paths):
        bar.update(paths - bar.n)
        bar.set_postfix(points=points)

    t0 = time.perf_counter()
    try:
        ws = build(seed=args.seed, threads=args.threads, progress=progress)
    finally:
        bar.close()
    out = args.out or default_out
    ws.save(out)
    stats = ws if args.component else ws.build_stats
    summary = {"degree": ws.degree, "paths": ws.paths,
               "failed_paths": stats.failed, "loops": stats.loops,
               "seconds": round(time.perf_counter() - t0, 2),
               "trace_test_residual": ws.trace_residual, "seed": ws.seed,
               "witness_set": ws.version, "path": str(out)}
    if args.component:
        summary = {"component": args.component, **summary}
    print(json.dumps(summary, indent=2))
    return 0


def _witness_verify(args):
    if args.component:
        from .components import load_component, verify_component

        out = verify_component(load_component(args.component, args.path),
                               threads=args.threads)
    else:
        from .witness_set import DEFAULT_PATH, load_witness_set, verify_witness_set

        ws = load_witness_set(args.path or DEFAULT_PATH)
        out = verify_witness_set(ws, threads=args.threads)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>24}: {v}")
    return 0 if out["ok"] else 1


def _print_result(out: dict, args, job: dict | None = None):
    """The result as --json asks (compact, or indented by --indent), else the summary
    for people (summary.solve_summary), with the job's line when it came from the API."""
    if args.real_only:
        out = {**out, "solutions": [s for s in out["solutions"] if s["real"]]}
    if args.json or args.indent is not None:
        print(json.dumps(out, indent=args.indent, separators=None if args.indent is not None
                         else (",", ":")))
        return
    from .summary import job_line, solve_summary

    if job is not None:
        print(job_line(job))
    print(solve_summary(out))


def _result_code(out: dict) -> int:
    # "partial" is the anchor method's answer by design (its reached real solutions)
    return EXIT_OK if out["status"] in ("complete", "partial") else EXIT_INCOMPLETE


def _solve(args):
    from .payload import InputError
    from .solve import solve

    try:
        with open(args.file, "rb") as f:
            text = f.read()
        res = solve(text, method=args.method, seed=args.seed, threads=args.threads,
                    certify=args.certify)
    except InputError as e:
        print(json.dumps({"error": "invalid input", "errors": e.errors}), file=sys.stderr)
        return EXIT_INPUT
    except OSError as e:
        print(f"trifocal solve: {e}", file=sys.stderr)
        return EXIT_INPUT
    out = res.to_json()
    _print_result(out, args)
    return _result_code(out)


def _estimate(args):
    """Robust estimation of one request (JSON file) here: progress bar on stderr, the
    summary (or --json) on stdout."""
    from .estimation import estimate_request
    from .estimation_input import parse_estimation
    from .payload import InputError

    try:
        req = _read_json(args.file)
        if not isinstance(req, dict):
            raise InputError([{"loc": "body", "msg": "expected a JSON object"}])
        opts = dict(req.get("options") or {})
        for key in ("seed", "solver", "threshold_px", "time_limit_s"):
            if getattr(args, key) is not None:
                opts[key] = getattr(args, key)
        inp = parse_estimation({**req, "options": opts})
    except InputError as e:
        print(json.dumps({"error": "invalid input", "errors": e.errors}), file=sys.stderr)
        return EXIT_INPUT
    except (OSError, ValueError) as e:
        print(f"trifocal estimate: {args.file}: {e}", file=sys.stderr)
        return EXIT_INPUT
    from tqdm import tqdm

    bar = tqdm(desc="ransac", unit=" samples", disable=args.quiet, file=sys.stderr)

    def progress(done, needed, inliers):
        bar.total = int(math.ceil(needed))
        bar.update(done - bar.n)
        bar.set_postfix(inliers=inliers)

    try:
        res = estimate_request(inp, progress=progress)
    finally:
        bar.close()
    out = res.to_dict()
    if args.json or args.indent is not None:
        print(json.dumps(out, indent=args.indent, separators=None if args.indent is not None
                         else (",", ":")))
    else:
        from .summary import estimation_summary

        print(estimation_summary(out))
    return EXIT_OK if out["status"] == "ok" else EXIT_INCOMPLETE


def _client_call(args, call):
    """Run call(client) against --url; service errors become exit codes with the
    problem's detail on stderr."""
    from . import client as tc

    try:
        with tc.Client(args.url, api_key=args.api_key) as c:
            return call(c)
    except tc.InvalidInput as e:
        print(f"trifocal {args.command}: {e}", file=sys.stderr)
        return EXIT_INPUT
    except tc.JobFailed as e:
        print(f"trifocal {args.command}: {e}", file=sys.stderr)
        return EXIT_INCOMPLETE
    except tc.WaitTimeout as e:
        print(f"trifocal {args.command}: {e}", file=sys.stderr)
        return EXIT_TIMEOUT
    except (tc.ApiError, tc.httpx.HTTPError) as e:
        print(f"trifocal {args.command}: {args.url}: {e}", file=sys.stderr)
        return EXIT_SERVICE


def _submit(args):
    from .client import load_payload

    try:
        payload = load_payload(args.file, method=args.method, seed=args.seed)
    except (OSError, ValueError, TypeError) as e:
        print(f"trifocal submit: {args.file}: {e}", file=sys.stderr)
        return EXIT_INPUT

    def call(c):
        job = c.submit(payload)
        if not args.wait:
            if args.json:
                print(json.dumps(job))
            else:  # the id alone: ID=$(trifocal submit FILE)
                print(job["id"])
                print(f"job {job['id']} {job['status']}"
                      + (" (an identical earlier job)" if job.get("deduplicated") else ""),
                      file=sys.stderr)
            return EXIT_OK
        return _wait_and_print(c, job["id"], args)

    return _client_call(args, call)


def _wait_and_print(c, job_id, args):
    job = c.wait(job_id, timeout=args.timeout, progress=not args.quiet)
    _print_result(job["result"], args, job)
    return _result_code(job["result"])


def _wait(args):
    return _client_call(args, lambda c: _wait_and_print(c, args.id, args))


def _read_json(path):
    with open(path, "rb") as f:
        return json.loads(f.read())


def _plot(args):
    """FILE: a result (trifocal solve --json), a job of the API (its result), an
    estimation result, or a payload, which is solved here first."""
    from . import plot

    try:
        doc = _read_json(args.file)
        payload = _read_json(args.input) if args.input else None
        size = _parse_size(args.size) if args.size else None
    except (OSError, ValueError) as e:
        print(f"trifocal plot: {e}", file=sys.stderr)
        return EXIT_INPUT
    if not plot.available():  # before a solve that would be wasted
        print("trifocal plot: pictures need matplotlib: pip install 'trifocal[plot]'",
              file=sys.stderr)
        return EXIT_UNAVAILABLE
    if isinstance(doc, dict) and "correspondences" in doc:  # a payload: solve it here
        from .payload import InputError
        from .solve import solve

        try:
            doc, payload = solve(doc, method=args.method).to_json(), payload or doc
        except InputError as e:
            print(json.dumps({"error": "invalid input", "errors": e.errors}), file=sys.stderr)
            return EXIT_INPUT
    elif isinstance(doc, dict) and isinstance(doc.get("result"), dict):
        doc = doc["result"]  # GET /v1/jobs/{id}
    try:
        png = plot.render(doc, payload, solution=args.solution, size=size)
    except plot.PlotError as e:
        print(f"trifocal plot: {e}", file=sys.stderr)
        return EXIT_INPUT
    with open(args.out, "wb") as f:
        f.write(png)
    print(f"wrote {args.out}", file=sys.stderr)
    return EXIT_OK


def _parse_size(text):
    w, sep, h = text.lower().partition("x")
    if not sep:
        raise ValueError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 1200x900")
    return int(w), int(h)


def _degrees(args):
    from pathlib import Path

    from tqdm import tqdm

    from .degrees import count_solutions, select, theorem6_markdown
    from .witness_set import load_witness_set

    problems = select(args.problems)
    t0 = time.perf_counter()
    rows = []
    print(f"{'problem':<22}{'paper':>7}  found per instance   match", flush=True)
    bar = tqdm(problems, desc="problems", file=sys.stderr, disable=args.quiet, leave=False)
    for p in bar:  # each line as its problem finishes
        bar.set_postfix(problem=p.name)
        r = count_solutions(p, args.instances, args.seed, threads=args.threads,
                            certify=args.certify)
        rows.append(r)
        found = ", ".join(str(x["found"]) for x in r["runs"])
        cert = ""
        if args.certify:
            cert = "  certified " + ", ".join(str(x["certified"]) for x in r["runs"])
        bar.write(f"{r['problem']:<22}{r['degree']:>7}  {found:<20} "
                  f"{'yes' if r['match'] else 'NO'}{cert}", file=sys.stdout)
    seconds = time.perf_counter() - t0
    if args.out:
        md = theorem6_markdown(rows, args.seed, load_witness_set().version, seconds)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(md)
        print(f"wrote {args.out}", file=sys.stderr)
    ok = all(r["match"] and r.get("certified_match", True) for r in rows)
    return 0 if ok else 1


def _starts_build(args):
    from tqdm import tqdm

    from .degrees import select
    from .problems import start_system_path
    from .start_build import build_start_system
    from .start_systems import DEFAULT_DIR

    directory = args.dir or DEFAULT_DIR
    todo = [p for p in select(args.problem)
            if args.force or not start_system_path(p.name, directory).exists()]
    summary = []
    bar = tqdm(todo, desc="start systems", file=sys.stderr, disable=args.quiet)
    for p in bar:  # resumable: finished problems are skipped unless --force
        bar.set_postfix(problem=p.name)
        ss = build_start_system(p.name, threads=args.threads)
        ss.save(directory)
        summary.append({"problem": p.name, **ss.certificate, "start_system": ss.version})
    print(json.dumps(summary, indent=1))
    return 0


def _starts_verify(args):
    from .start_build import verify_start_system
    from .start_systems import DEFAULT_DIR, available, load_start_system

    directory = args.dir or DEFAULT_DIR
    names = args.problem or available(directory)
    ok = True
    for name in names:
        ss = load_start_system(name, directory)
        out = {"problem": name, "ok": False, "error": "not built"} if ss is None else \
            verify_start_system(ss, threads=args.threads)
        ok &= out["ok"]
        print(json.dumps(out))
    return 0 if ok and names else 1


def _stage_bars(name, quiet):
    """(bars, progress): one tqdm bar per stage of an anchor build (connectivity, labels,
    ...), opened as progress(stage, n_done, total) first names it; close bars after."""
    from tqdm import tqdm

    bars = {}

    def progress(stage, n, total):
        if stage not in bars:
            for old in bars.values():
                old.close()
            bars[stage] = tqdm(desc=f"{name} {stage}", total=total, unit=" paths",
                               file=sys.stderr, disable=quiet)
        bars[stage].update(n)

    return bars, progress


def _selector_shape_arguments(p, default):
    p.add_argument("--selector-hidden", type=int, default=None,
                   help=f"the MLP selector's hidden width (default: {default})")
    p.add_argument("--selector-epochs", type=int, default=None,
                   help=f"the MLP selector's training epochs (default: {default})")


def _anchors_build(args):
    from pathlib import Path

    from . import anchors
    from .anchor_build import BuildOptions, build_anchor_set

    out = Path(args.out) if args.out else anchors.ANCHOR_DIR
    given = {k: getattr(args, k) for k in ("seed", "candidates", "train", "threads",
                                           "selector_train", "selector_hidden",
                                           "selector_epochs")
             if getattr(args, k) is not None}
    options = BuildOptions(**given)
    for name in args.problem or anchors.ANCHOR_PROBLEMS:
        path = anchors.anchor_path(name, out)
        if path.exists() and not args.force:  # resumable: built ones are skipped
            print(json.dumps({"problem": name, "skipped": "already built (--force rebuilds)",
                              "path": str(path)}), flush=True)
            continue
        partial = out / f"{name}.partial.npz"  # an interrupted build resumes from it
        bars, progress = _stage_bars(name, args.quiet)
        t0 = time.perf_counter()
        try:
            aset = build_anchor_set(name, options, partial=partial, progress=progress)
        finally:
            for bar in bars.values():
                bar.close()
        saved = aset.save(out)
        partial.unlink(missing_ok=True)
        m = aset.meta
        print(json.dumps({"problem": name, "anchors": aset.n_anchors,
                          "connectivity_rate": round(m["connectivity_rate"], 4),
                          "candidates_covered": round(m["candidates_covered"], 4),
                          "train_labelled": round(m["train_labelled"], 4),
                          "seconds": round(time.perf_counter() - t0, 1),
                          "anchor_set": aset.version, "path": str(saved)}), flush=True)
    return 0


def _anchors_retrain(args):
    from pathlib import Path

    from . import anchors
    from .anchor_build import retrain_selector

    src = Path(args.dir) if args.dir else anchors.ANCHOR_DIR
    out = Path(args.out) if args.out else src
    for name in args.problem:
        aset = anchors.load_anchor_set(name, src)
        if aset is None:
            print(f"trifocal anchors retrain: no {name} set in {src}", file=sys.stderr)
            return 2
        before = aset.version
        partial = out / f"{name}.retrain.partial.npz"
        bars, progress = _stage_bars(name, args.quiet)
        try:
            aset = retrain_selector(aset, args.selector_train, args.threads, partial, progress,
                                    args.selector_hidden, args.selector_epochs)
        finally:
            for bar in bars.values():
                bar.close()
        saved = aset.save(out)
        partial.unlink(missing_ok=True)
        print(json.dumps({"problem": name, "selector_scenes": aset.meta["selector_scenes"],
                          "selector_labelled": round(aset.meta["selector_labelled"], 4),
                          "seconds": aset.meta["selector_retrained"]["seconds"],
                          "anchor_set_before": before, "anchor_set": aset.version,
                          "path": str(saved)}), flush=True)
    return 0


def _anchors_verify(args):
    from .anchor_build import verify_anchor_set
    from .anchors import ANCHOR_DIR, available_anchor_sets, load_anchor_set

    directory = args.dir or ANCHOR_DIR
    names = args.problem or available_anchor_sets(directory)
    ok = True
    for name in names:
        aset = load_anchor_set(name, directory)
        out = {"problem": name, "ok": False, "error": "not built"} if aset is None else \
            verify_anchor_set(aset)
        ok &= out["ok"]
        if args.json:
            print(json.dumps(out), flush=True)
        else:
            for k, v in out.items():
                print(f"{k:>22}: {v}")
            print(flush=True)
    if not names:
        print(f"no anchor sets in {directory}", file=sys.stderr)
    return 0 if ok and names else 1


def _payload_args(p, methods):
    p.add_argument("--method", choices=methods, default=None,
                   help="overrides options.method (anchor: a few real paths, partial answer)")
    p.add_argument("--seed", type=int, default=None, help="overrides options.seed")


def _output_args(p):
    p.add_argument("--json", action="store_true",
                   help="print the full result as JSON (compact; see --indent)")
    p.add_argument("--indent", type=int, default=None, metavar="N",
                   help="JSON indented by N spaces (implies --json)")
    p.add_argument("--compact", action="store_true", dest="json",
                   help="same as --json (one-line JSON)")
    p.add_argument("--real-only", action="store_true",
                   help="JSON: leave out the complex solutions (the counts stay)")


def _service_args(p):
    p.add_argument("--url", default=DEFAULT_URL, help=f"the API (default {DEFAULT_URL})")
    p.add_argument("--api-key", default=None,
                   help="bearer key, when the service has TRIFOCAL_API_KEYS")


def _wait_args(p):
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up after S seconds (exit 4; the job goes on)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser():
    from .estimation_input import SOLVERS
    from .payload import ANCHOR_PROBLEMS, METHODS

    p = argparse.ArgumentParser(prog="trifocal", description=__doc__, epilog=EXIT_CODES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("serve", add_help=False,
                   help="the HTTP API and workers (embedded Redis without REDIS_URL); "
                        "trifocal serve --help")
    w = sub.add_parser("witness", help="the pseudo-witness set of the calibrated trifocal variety")
    wsub = w.add_subparsers(dest="action", required=True)
    b = wsub.add_parser("build", help="compute it by monodromy, certify by the trace test")
    b.add_argument("--seed", type=int, default=None, help="random seed (default: the stored set's)")
    b.add_argument("--out", default=None, help="output .npz (default: the packaged file)")
    b.add_argument("--threads", type=int, default=None)
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.add_argument("--component", choices=COMPONENT_NAMES, default=None,
                   help=COMPONENT_HELP)
    b.set_defaults(func=_witness_build)
    v = wsub.add_parser("verify", help="recompute residuals, distinctness and the trace test")
    v.add_argument("--json", action="store_true")
    v.add_argument("--path", default=None)
    v.add_argument("--threads", type=int, default=None)
    v.add_argument("--component", choices=COMPONENT_NAMES, default=None,
                   help=COMPONENT_HELP)
    v.set_defaults(func=_witness_verify)

    s = sub.add_parser("solve", help="solve one payload (JSON file) here and print a summary "
                                     "(--json: the full result)", epilog=EXIT_CODES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("file")
    _payload_args(s, METHODS)
    _output_args(s)
    s.add_argument("--threads", type=int, default=None)
    s.add_argument("--certify", action="store_true", default=None,
                   help="sets options.certify: interval (Krawczyk) certificates of the "
                        "solutions (README, Certificates)")
    s.set_defaults(func=_solve)

    su = sub.add_parser("submit", help="queue one payload (JSON file) on a running service; "
                                       "prints the job id (--wait: the result)",
                        epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    su.add_argument("file")
    _payload_args(su, METHODS)
    _service_args(su)
    su.add_argument("--wait", action="store_true", help="wait for it and print the result")
    _wait_args(su)
    _output_args(su)
    su.set_defaults(func=_submit)

    wa = sub.add_parser("wait", help="wait for a job of the service and print its result",
                        epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    wa.add_argument("id", help="job id (trifocal submit prints it)")
    _service_args(wa)
    _wait_args(wa)
    _output_args(wa)
    wa.set_defaults(func=_wait)

    es = sub.add_parser("estimate", help="robust estimation of the three cameras from many "
                                         "point and line tracks with outliers (JSON file)",
                        epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    es.add_argument("file")
    es.add_argument("--seed", type=int, default=None, help="overrides options.seed")
    es.add_argument("--solver", choices=SOLVERS, default=None,
                    help="overrides options.solver")
    es.add_argument("--threshold-px", type=float, default=None, dest="threshold_px",
                    help="overrides options.threshold_px")
    es.add_argument("--time-limit-s", type=float, default=None, dest="time_limit_s",
                    help="overrides options.time_limit_s")
    es.add_argument("--json", action="store_true", help="print the full result as JSON")
    es.add_argument("--indent", type=int, default=None, metavar="N",
                    help="JSON indented by N spaces (implies --json)")
    es.add_argument("--quiet", action="store_true", help="no progress bar")
    es.set_defaults(func=_estimate)

    pl = sub.add_parser("plot", help="draw a result's cameras, points and lines as a PNG "
                                     "(needs trifocal[plot])",
                        epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("file", help="a result (trifocal solve --json), a job of the API, an "
                                 "estimation result, or a payload (solved here first)")
    pl.add_argument("-o", "--out", required=True, help="the PNG to write")
    pl.add_argument("--input", default=None, metavar="PAYLOAD",
                    help="the payload (or estimation input) the result answers: its points "
                         "and lines are triangulated and drawn")
    pl.add_argument("--solution", type=int, default=None, metavar="K",
                    help="only the K-th real solution (numbered as in the summary)")
    pl.add_argument("--size", default=None, metavar="WxH", help="pixels (default: by panels)")
    pl.add_argument("--method", choices=METHODS, default=None,
                    help="when FILE is a payload: overrides options.method")
    pl.set_defaults(func=_plot)

    st = sub.add_parser("starts", help="start systems of the optimal solvers")
    stsub = st.add_subparsers(dest="action", required=True)
    sb = stsub.add_parser("build", help="solve and certify (resumable: skips built ones)")
    sb.add_argument("--problem", nargs="*", default=None, help="names (default: all 66)")
    sb.add_argument("--force", action="store_true", help="rebuild existing ones")
    sb.add_argument("--dir", default=None)
    sb.add_argument("--threads", type=int, default=None)
    sb.add_argument("--quiet", action="store_true")
    sb.set_defaults(func=_starts_build)
    sv = stsub.add_parser("verify", help="recompute the certificates of stored start systems")
    sv.add_argument("--problem", nargs="*", default=None)
    sv.add_argument("--dir", default=None)
    sv.add_argument("--threads", type=int, default=None)
    sv.set_defaults(func=_starts_verify)

    an = sub.add_parser("anchors", help="anchor sets of the anchor method (RANSAC speed)")
    ansub = an.add_subparsers(dest="action", required=True)
    ab = ansub.add_parser("build", help="build anchor sets (resumable: skips built ones, an "
                                        "interrupted build resumes from its partial file)")
    ab.add_argument("--problem", nargs="*", default=None, choices=ANCHOR_PROBLEMS,
                    help="names (default: all five)")
    ab.add_argument("--seed", type=int, default=None, help="default: BuildOptions' (2026)")
    ab.add_argument("--candidates", type=int, default=None,
                    help="candidate scenes per family (default: BuildOptions')")
    ab.add_argument("--train", type=int, default=None,
                    help="training scenes per family (default: BuildOptions')")
    ab.add_argument("--selector-train", type=int, default=None,
                    help="more labelled scenes per family for the MLP selector only, not "
                         "stored (default: BuildOptions')")
    _selector_shape_arguments(ab, "BuildOptions'")
    ab.add_argument("--out", default=None, help="directory (default: the packaged one)")
    ab.add_argument("--force", action="store_true", help="rebuild existing ones")
    ab.add_argument("--threads", type=int, default=None)
    ab.add_argument("--quiet", action="store_true", help="no progress bar")
    ab.set_defaults(func=_anchors_build)
    ar = ansub.add_parser("retrain", help="train a built set's MLP selector again on more "
                                          "labelled scenes (the set a build with that "
                                          "--selector-train gives; resumable)")
    ar.add_argument("--problem", nargs="+", required=True, choices=ANCHOR_PROBLEMS)
    ar.add_argument("--selector-train", type=int, required=True,
                    help="labelled scenes per family for the MLP only, not stored")
    _selector_shape_arguments(ar, "the set's own")
    ar.add_argument("--dir", default=None, help="where the set is (default: the packaged one)")
    ar.add_argument("--out", default=None, help="where to write it (default: --dir)")
    ar.add_argument("--threads", type=int, default=2)
    ar.add_argument("--quiet", action="store_true", help="no progress bar")
    ar.set_defaults(func=_anchors_retrain)
    av = ansub.add_parser("verify", help="anchor residuals and held-out success per family")
    av.add_argument("--problem", nargs="*", default=None, choices=ANCHOR_PROBLEMS)
    av.add_argument("--dir", default=None, help="directory (default: the packaged one)")
    av.add_argument("--json", action="store_true", help="one JSON line per problem")
    av.set_defaults(func=_anchors_verify)

    d = sub.add_parser("degrees", help="reproduce Theorem 6 on random complex instances")
    d.add_argument("--instances", type=int, default=2)
    d.add_argument("--problems", nargs="*", default=None, help="names, e.g. 1PPP+4PPL")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default=None,
                   help="also write the markdown report here (e.g. results/theorem6.md)")
    d.add_argument("--threads", type=int, default=None)
    d.add_argument("--certify", action="store_true",
                   help="also certify every instance's solutions (interval Krawczyk "
                        "tests): a certified-distinct column; exit 1 unless it is the "
                        "degree")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=_degrees)
    return p


def _exec_serve(args):
    """Become `python -m service.serve ARGS` (same process id, so signals reach it): the
    service has its own parser, and the solver core imports nothing of it."""
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, [sys.executable, "-m", SERVE_MODULE, *args])


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["serve"]:
        _exec_serve(argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == "witness" and getattr(args, "seed", 0) is None:
        if args.component:
            from .components import DEFAULT_SEED
        else:
            from .witness_set import DEFAULT_SEED

        args.seed = DEFAULT_SEED
    try:
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not at exit
        return code
    except BrokenPipeError:
        # the reader has gone (| head): stop quietly; stdout goes to /dev/null so the
        # interpreter's own flush at exit does not complain either
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_PIPE


if __name__ == "__main__":
    sys.exit(main())
