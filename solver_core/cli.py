"""`trifocal` command line."""

import argparse
import json
import sys
import time


def _witness_build(args):
    from tqdm import tqdm

    from .witness_set import DEFAULT_PATH, build_witness_set

    bar = tqdm(desc="monodromy", unit=" paths", disable=args.quiet, file=sys.stderr)

    def progress(points, paths):
        bar.update(paths - bar.n)
        bar.set_postfix(points=points)

    t0 = time.perf_counter()
    try:
        ws = build_witness_set(seed=args.seed, threads=args.threads, progress=progress)
    finally:
        bar.close()
    out = args.out or DEFAULT_PATH
    ws.save(out)
    summary = {"degree": ws.degree, "paths": ws.paths,
               "failed_paths": ws.build_stats.failed, "loops": ws.build_stats.loops,
               "seconds": round(time.perf_counter() - t0, 2),
               "trace_test_residual": ws.trace_residual, "seed": ws.seed,
               "witness_set": ws.version, "path": str(out)}
    print(json.dumps(summary, indent=2))
    return 0


def _witness_verify(args):
    from .witness_set import DEFAULT_PATH, load_witness_set, verify_witness_set

    ws = load_witness_set(args.path or DEFAULT_PATH)
    out = verify_witness_set(ws, threads=args.threads)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>24}: {v}")
    return 0 if out["ok"] else 1


def build_parser():
    p = argparse.ArgumentParser(prog="trifocal", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    w = sub.add_parser("witness", help="the pseudo-witness set of the calibrated trifocal variety")
    wsub = w.add_subparsers(dest="action", required=True)
    b = wsub.add_parser("build", help="compute it by monodromy, certify by the trace test")
    b.add_argument("--seed", type=int, default=None, help="random seed (default: the stored set's)")
    b.add_argument("--out", default=None, help="output .npz (default: the packaged file)")
    b.add_argument("--threads", type=int, default=None)
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_witness_build)
    v = wsub.add_parser("verify", help="recompute residuals, distinctness and the trace test")
    v.add_argument("--json", action="store_true")
    v.add_argument("--path", default=None)
    v.add_argument("--threads", type=int, default=None)
    v.set_defaults(func=_witness_verify)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    if getattr(args, "seed", 0) is None:
        from .witness_set import DEFAULT_SEED

        args.seed = DEFAULT_SEED
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
