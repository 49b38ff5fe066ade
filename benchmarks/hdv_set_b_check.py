"""Confirmation of the HDV default on set B, the data no HDV fit, rule or choice has used.

    python benchmarks/hdv_set_b_check.py --spectrum-fit DIR/gipps.json [--json OUT]

The rule was registered in docs/hdv_models.md ("Confirmation on set B") before the first run:
the spectrum-term Gipps fit replaces the gap-only `gipps:calibrated` and becomes the default HDV
iff on set B (a) its per-link DR is within 0.1 of the field's, (b) its per-link DR error is no
larger than the gap-only Gipps', (c) its gap RMSE is no worse than `idm:calibrated`'s and (d)
15-HDV platoons behind every set-B leader >= 30 s do not collide. This script prints the
numbers and the verdict; it changes nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mixedplatoon.calibration.rule import field_summary, model_summary, split_data
from mixedplatoon.calibration.validate import TOL_DR_LINK
from mixedplatoon.physics.hdv.registry import params_from_dict, resolve_hdv


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spectrum-fit", type=Path, required=True,
                    help="gipps.json written by `calibrate fit --model gipps --spectrum-weight 1`")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    fit = json.loads(args.spectrum_fit.read_text(encoding="utf-8"))
    spectrum = params_from_dict("gipps", fit.get("params"), str(args.spectrum_fit))
    data = split_data("all", source="B")
    fld = field_summary(data)
    rows = {"idm:calibrated": model_summary(resolve_hdv("idm:calibrated"), data),
            "gipps:calibrated (gap only)": model_summary(resolve_hdv("gipps:calibrated"), data),
            "gipps spectrum fit": model_summary(spectrum, data)}
    print(f"set B: {len(data.pairs)} pairs, {len(data.chains)} chains, "
          f"{len(data.leaders)} leaders >= 30 s; spectrum fit: {fit.get('rule', {}).get('chosen')}")
    print(f"{'':<30}{'DR link':>9}{'|err|':>7}{'gap RMSE':>10}{'v RMSE':>8}{'DR15':>7}"
          f"{'min gap':>9}{'coll':>6}")
    print(f"{'field':<30}{fld['dr_link']:>9.3f}   (median {fld['dr_link_median']:.3f}, IQR "
          f"{fld['dr_link_iqr'][0]:.2f}-{fld['dr_link_iqr'][1]:.2f})")
    for name, r in rows.items():
        lp = r["long_platoon"]
        print(f"{name:<30}{r['dr_link']:>9.3f}{abs(r['dr_link'] - fld['dr_link']):>7.3f}"
              f"{r['gap_rmse_m']:>10.3f}{r['speed_rmse_mps']:>8.3f}{lp['dr_last']:>7.3f}"
              f"{lp['min_gap_m']:>9.2f}{lp['collisions']:>6d}")
    spec, gap_only, idm = (rows["gipps spectrum fit"], rows["gipps:calibrated (gap only)"],
                           rows["idm:calibrated"])
    err = abs(spec["dr_link"] - fld["dr_link"])
    verdict = {"a_dr_link_within_tol": err <= TOL_DR_LINK,
               "b_not_worse_than_gap_only": err <= abs(gap_only["dr_link"] - fld["dr_link"]),
               "c_gap_rmse_not_worse_than_idm": spec["gap_rmse_m"] <= idm["gap_rmse_m"],
               "d_no_collision": spec["long_platoon"]["collisions"] == 0}
    verdict["adopt"] = all(verdict.values())
    print("verdict:", ", ".join(f"{k}={v}" for k, v in verdict.items()))
    if args.json:
        args.json.write_text(json.dumps({"field": fld, "models": rows, "verdict": verdict},
                                        indent=1, default=float), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
