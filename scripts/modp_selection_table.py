"""The tables of docs/method.md, "Choosing MoDP's setting and length": MoDP settings and MoDP lengths on selection
episodes, from the runs of scripts/modp_selection.sh.

Settings (``<runs>/settings/<interface>/<protocol>/<group>/<method>/seed0``): per setting, agent and env NMI of the
prototypes on the training cells against their chance levels, the share of the mixture the kept pairs hold,
whether the learned routing beats uniform routing, and held-out selection success; the rule's choice.
Length (``<runs>/length/<interface>/...``): MoDP and its paired control per fine-tuning length; the rule's choice.

    python scripts/modp_selection_table.py --interface shared --protocol block [--runs results/modp-selection]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

from modp_bench import provenance

GROUPS = ("cross-agent", "cross-env")
SETTINGS = {
    "modp": "default (baselines/modp.yaml)",
    "modp-sel-agent-env-mean": "embedding agent_env_mean",
    "modp-sel-sparse": "lambda_s 0.1",
    "modp-sel-k3": "K = 3 prototypes",
    "modp-sel-gamma0.1": "gamma 0.1",
    "modp-sel-warmup1000": "1000 AEPD warm-up steps",
}
LENGTHS = {500: ("modp-ft500", "hpt-equal-ft500"), 1000: ("modp", "hpt-equal-steps"),
           2500: ("modp-ft2500", "hpt-equal-ft2500"), 5000: ("modp-ft5000", "hpt-equal-ft5000")}  # fmt: skip
#: The rule's bars (written before the runs): NMI this far above chance, the kept pairs hold this share.
NMI_MARGIN, MASS_BAR = 0.2, 0.5


def load(root: Path, group: str, method: str) -> dict | None:
    try:
        m = json.loads((root / group / method / "seed0" / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    return m if m.get("complete") is True and m.get("eval_seeds") == "selection" else None


def success(m: dict | None) -> float | None:
    """A run's held-out selection success (``avg_success_once``); None for a run not there."""
    return m.get("avg_success_once") if m else None


def pi_base_rates(root: Path) -> list[float | None]:
    """Per group, the success of π_base (the stage's hpt run, the start of every MoDP run and control)."""
    return [success(load(root, g, "hpt")) for g in GROUPS]


def val_action_loss(m: dict | None) -> float | None:
    if m is None:
        return None
    if "mechanism" in m:
        return (m["mechanism"].get("learned") or {}).get("action_loss_train")
    return (m.get("final_losses") or {}).get("val_loss")


def mean(xs: list[float | None]) -> float | None:
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def fmt(x: float | None, spec: str = ".2f") -> str:
    return "—" if x is None else format(x, spec)


def setting_row(root: Path, method: str) -> dict:
    runs = {g: load(root, g, method) for g in GROUPS}
    row: dict = {"method": method, "change": SETTINGS[method], "complete": all(runs.values())}
    per: dict[str, list] = {
        k: [] for k in ("agent", "env", "agent_chance", "env_chance", "mass", "entropy", "success", "uniform")
    }
    acts = []
    for g, m in runs.items():
        row[g] = success(m)
        if m is None:
            continue
        mech = m.get("mechanism") or {}
        d = mech.get("diagnostics_train") or {}
        for label, key in (("agent", "agent_purity"), ("env", "env_purity")):
            per[label].append((d.get(key) or {}).get("nmi"))
            per[f"{label}_chance"].append((d.get(key) or {}).get("nmi_chance"))
        per["mass"].append(d.get("route_mass_mean"))
        ent = d.get("mean_normalised_entropy") or {}
        per["entropy"].append(mean([ent.get("agent"), ent.get("env")]))
        per["success"].append(success(m))
        per["uniform"].append((mech.get("uniform") or {}).get("success"))
        acts.append(mech.get("routing_acts"))
    row.update({k: mean(v) for k, v in per.items()})
    row["acts"] = f"{sum(a is True for a in acts)}/{len(acts)}"
    margins = [None if row[x] is None or row[f"{x}_chance"] is None else row[x] - row[f"{x}_chance"]
               for x in ("agent", "env")]  # fmt: skip
    row["qualifies"] = (
        row["complete"]
        and all(x is not None and x >= NMI_MARGIN for x in margins)
        and row["mass"] is not None
        and row["mass"] >= MASS_BAR
    )
    return row


def settings_table(root: Path) -> tuple[list[str], list[dict]]:
    rows = [setting_row(root, m) for m in SETTINGS]
    lines = [
        "| setting | agent NMI (chance) | env NMI (chance) | kept-pair mass | routing entropy | learned beats "
        "uniform | selection success | cross-agent | cross-env | uniform routing | qualifies |",
        "|---|---|---|---:|---:|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        done = "" if r["complete"] else " (incomplete)"
        lines.append(
            f"| {r['change']}{done} | {fmt(r['agent'])} ({fmt(r['agent_chance'])}) | {fmt(r['env'])} "
            f"({fmt(r['env_chance'])}) | {fmt(r['mass'])} | {fmt(r['entropy'])} | {r['acts']} | "
            f"{fmt(r['success'])} | {fmt(r['cross-agent'])} | {fmt(r['cross-env'])} | {fmt(r['uniform'])} | "
            f"{'yes' if r['qualifies'] else 'no'} |"
        )
    per_group = pi_base_rates(root)
    lines.append(
        f"| π_base (the hpt run MoDP starts from; no MoDP) | | | | | | {fmt(mean(per_group))} | "
        f"{' | '.join(fmt(x) for x in per_group)} | | |"
    )
    lines += ["", "Success: the held-out cells' selection success under the learned routing (uniform routing: "
              "under uniform weights over all prototype pairs), means over the runs of the two groups; "
              "30 episodes per cell."]  # fmt: skip
    complete = [r for r in rows if r["complete"]]
    lines.append("")
    if len(complete) < len(rows):
        lines.append("Not every setting is complete: none is chosen yet.")
        return lines, rows
    good = [r for r in rows if r["qualifies"]]
    pool = good or rows
    best = max(pool, key=lambda r: (r["success"] or 0.0, r["mass"] or 0.0, r["method"] == "modp"))
    if good:
        lines.append(f"**Chosen: {best['change']}** (`{best['method']}`): qualifies, highest selection success.")
    else:
        lines.append(
            f"No setting qualifies (agent and env NMI >= chance + {NMI_MARGIN}, kept-pair mass >= {MASS_BAR}): "
            f"no setting found here makes the mechanism act. **Chosen by selection success: {best['change']}** "
            f"(`{best['method']}`)."
        )
    return lines, rows


def length_table(root: Path) -> tuple[list[str], list[dict]]:
    rows = []
    for steps, (modp, control) in LENGTHS.items():
        r: dict = {"steps": steps}
        for key, method in (("modp", modp), ("control", control)):
            runs = [load(root, g, method) for g in GROUPS]
            r[key] = mean([success(m) for m in runs])
            for g, m in zip(GROUPS, runs, strict=True):
                r[f"{key}_{g}"] = success(m)
            r[f"{key}_episodes"] = sum(sum(c["episodes"] for c in m["cells"].values()) for m in runs if m)
            r[f"{key}_complete"] = all(runs)
            # the imitation loss on the training cells' validation batches: HPT's val_loss, MoDP's action part
            r[f"{key}_val"] = mean([val_action_loss(m) for m in runs])
            if key == "modp":
                mech = [(m.get("mechanism") or {}) if m else {} for m in runs]
                r["uniform"] = mean([(x.get("uniform") or {}).get("success") for x in mech])
                r["acts"] = f"{sum(x.get('routing_acts') is True for x in mech)}/{sum(bool(x) for x in mech)}"
        rows.append(r)
    per_group = " | ".join(f"{g}: MoDP / control" for g in GROUPS)
    lines = [
        "| MoDP fine-tuning steps | MoDP selection success | control selection success | MoDP − control | "
        f"{per_group} | MoDP under uniform routing | learned beats uniform | MoDP val action loss | "
        "control val action loss |",
        "|---:|---:|---:|---:|" + "---:|" * len(GROUPS) + "---:|---|---:|---:|",
    ]
    base_rates = pi_base_rates(root)
    for r in rows:
        diff = None if r["modp"] is None or r["control"] is None else r["modp"] - r["control"]
        done = "" if r["modp_complete"] and r["control_complete"] else " (incomplete)"
        groups = " | ".join(f"{fmt(r[f'modp_{g}'])} / {fmt(r[f'control_{g}'])}" for g in GROUPS)
        lines.append(
            f"| {r['steps']}{done} | {fmt(r['modp'])} | {fmt(r['control'])} | {fmt(diff, '+.2f')} | {groups} | "
            f"{fmt(r['uniform'])} | {r['acts']} | {fmt(r['modp_val'], '.4f')} | {fmt(r['control_val'], '.4f')} |"
        )
    lines.append(
        f"| 0 (π_base, the hpt run both start from) | {fmt(mean(base_rates))} | | | "
        f"{' | '.join(fmt(x) for x in base_rates)} | | | | |"
    )
    lines += ["", "Success: the held-out cells' selection success, means over the two groups (per group: MoDP / "
              "its paired control); uniform routing: MoDP under uniform weights over all prototype pairs; learned "
              "beats uniform: runs whose mechanism check says the learned routing does better "
              "(routing_acts)."]  # fmt: skip
    lines.append("")
    if not all(r["modp_complete"] and r["control_complete"] for r in rows):
        lines.append("Not every length is complete: none is chosen yet.")
    else:
        top = max(rows, key=lambda r: r["modp"])
        se = math.sqrt(top["modp"] * (1 - top["modp"]) / max(top["modp_episodes"], 1))
        best = min((r for r in rows if r["modp"] >= top["modp"] - se), key=lambda r: r["steps"])
        lines.append(f"**Chosen length: {best['steps']} fine-tuning steps**: the shortest whose MoDP selection "
                     f"success is within one standard error ({se:.3f}) of the highest ({top['modp']:.2f} at "
                     f"{top['steps']}). The control gets the same steps.")  # fmt: skip
    return lines, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--interface", required=True)
    ap.add_argument("--protocol", required=True)
    ap.add_argument("--runs", type=Path, default=Path("results/modp-selection"))
    args = ap.parse_args()
    rule = ('The rule (docs/method.md, "Choosing MoDP\'s setting and length"), fixed before these runs. Seed 0, '
            f"groups {', '.join(GROUPS)} (means over the two), 30 selection episodes per held-out cell, interface "
            f"`{args.interface}`, protocol `{args.protocol}`.\n")  # fmt: skip
    parts = [f"# MoDP settings and length on selection episodes\n\n{rule}"]
    csv_rows: list[list] = []
    sroot = args.runs / "settings" / args.interface / args.protocol
    if sroot.is_dir():
        lines, rows = settings_table(sroot)
        parts += ["## Settings (1000 fine-tuning steps)\n", "\n".join(lines), ""]
        csv_rows += [["stage", "method", "agent_nmi", "agent_nmi_chance", "env_nmi", "env_nmi_chance", "route_mass",
                      "routing_entropy", "success", "success_cross_agent", "success_cross_env", "success_uniform",
                      "qualifies"]]  # fmt: skip
        csv_rows += [["settings", r["method"], r["agent"], r["agent_chance"], r["env"], r["env_chance"], r["mass"],
                      r["entropy"], r["success"], r["cross-agent"], r["cross-env"], r["uniform"], r["qualifies"]]
                     for r in rows]  # fmt: skip
    lroot = args.runs / "length" / args.interface / args.protocol
    if lroot.is_dir():
        lines, rows = length_table(lroot)
        parts += ["## Length (the chosen setting)\n", "\n".join(lines), ""]
        csv_rows += [["stage", "steps", "modp_success", "control_success",
                      *[f"{k}_success_{g.replace('-', '_')}" for g in GROUPS for k in ("modp", "control")],
                      "modp_success_uniform", "modp_val_action_loss", "control_val_action_loss"]]  # fmt: skip
        csv_rows += [["length", r["steps"], r["modp"], r["control"],
                      *[r[f"{k}_{g}"] for g in GROUPS for k in ("modp", "control")],
                      r["uniform"], r["modp_val"], r["control_val"]] for r in rows]  # fmt: skip
    out = args.runs / args.interface
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance.collect()
    (out / "modp_selection.md").write_text("\n".join(parts) + "\n" + provenance.markdown_footer(prov))
    with (out / "modp_selection.csv").open("w", newline="") as f:
        csv.writer(f).writerows(csv_rows)
    print(f"wrote {out / 'modp_selection.md'} and modp_selection.csv")


if __name__ == "__main__":
    main()
