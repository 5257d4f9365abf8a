#!/usr/bin/env python3
"""Compare two mpflow run reports (the JSON of `mpflow run --report`).

    .ci/compare-reports.py OLD.json NEW.json [--pressure-tol 1e-12]

Timing fields (wall_seconds, particle_steps_per_second, threads) are
skipped. Every other number must be identical, except quantities computed
from point pressures, which the dynamics do not depend on: the equation of
state may be evaluated in another algebraic form (e.g. (K/rho0) rho - K
instead of K (rho/rho0 - 1)), which changes a reported pressure by a few
units of K times the machine epsilon. Pressures, pressure forces, bed
pressures, energies and the momentum residual may then differ by
`--pressure-tol` relative to the largest value of the same field; what is
computed from them in turn (relative errors, spreads, the energy drift, a
difference of nearly equal numbers) is listed but not held to a tolerance.

Prints every difference it finds and exits 1 if any is outside the rules.
"""
import argparse
import json
import re
import sys

TIMING = {"wall_seconds", "particle_steps_per_second", "threads"}
# Paths (slash-joined, indices as [n]) of pressure-derived numbers.
PRESSURE = [
    r"^/series/(energy|bottom_pressure)\[\d+\]\[1\]$",
    r"^/metrics\[\d+\]/(value|last)$",  # filtered by metric name below
    r"^/sections\[\d+\]/points\[\d+\]\[1\]$",
    r"^/sections\[\d+\]/bins\[\d+\]/p$",
    r"^/sections\[\d+\]/integrals/pressure_force$",
    r"^/sections\[\d+\]/nondimensional/points\[\d+\]\[1\]$",
]
# Computed from pressure-derived values: reported, not held to the tolerance.
SECOND_ORDER = [r"^/stability/energy_drift$", r"^/metrics\[\d+\]/(spread|relative_error)$"]
PRESSURE_METRICS = {"bottom_pressure", "bed_pressure", "momentum_residual"}


def leaves(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            if k not in TIMING:
                yield from leaves(v, path + "/" + k)
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from leaves(v, "%s[%d]" % (path, i))
    else:
        yield path, x


def family(path):
    """The field a value belongs to, with the indices of list entries dropped."""
    return re.sub(r"\[\d+\]", "[]", path)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--pressure-tol", type=float, default=1e-11)
    a = ap.parse_args()
    old, new = json.load(open(a.old)), json.load(open(a.new))
    lo, ln = dict(leaves(old)), dict(leaves(new))
    metric_names = {i: m["name"] for i, m in enumerate(old.get("metrics", []))}
    scale = {}
    for p, v in lo.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            f = family(p)
            scale[f] = max(scale.get(f, 0.0), abs(v))
    bad, rounded, worst, second = [], 0, 0.0, []
    for p in sorted(set(lo) | set(ln)):
        if p not in lo or p not in ln:
            bad.append((p, "only in %s" % ("new" if p in ln else "old")))
            continue
        x, y = lo[p], ln[p]
        if x == y:
            continue
        pressure = any(re.match(r, p) for r in PRESSURE)
        derived = any(re.match(r, p) for r in SECOND_ORDER)
        m = re.match(r"^/metrics\[(\d+)\]/", p)
        if m and metric_names.get(int(m.group(1))) not in PRESSURE_METRICS:
            pressure = derived = False
        if derived:
            second.append((p, "%r vs %r" % (x, y)))
            continue
        if pressure and isinstance(x, (int, float)) and isinstance(y, (int, float)):
            rel = abs(x - y) / max(scale[family(p)], 1e-300)
            worst = max(worst, rel)
            if rel <= a.pressure_tol:
                rounded += 1
                continue
        bad.append((p, "%r vs %r" % (x, y)))
    n = len(lo)
    print("%d values compared; %d identical, %d pressure-derived within %.0e (largest %.2e), "
          "%d computed from those, %d differ"
          % (n, n - rounded - len(second) - len(bad), rounded, a.pressure_tol, worst, len(second), len(bad)))
    for p, what in second:
        print("  (from pressures) %s: %s" % (p, what))
    for p, what in bad[:20]:
        print("  %s: %s" % (p, what))
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
