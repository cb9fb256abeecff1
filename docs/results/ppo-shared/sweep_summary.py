"""sweep.sh's table: one row per setting directory (config.json and one s<seed>.json per seed)."""
import glob, json, os, statistics, sys

results = json.load(open(sys.argv[1]))["results"]["tasks"]
optimum = {t: r["optimum_return"] for t, r in results.items()}
learn = [f"T{i}" for i in range(8)]
play = [f"T{i}" for i in range(8, 12)]


def mean_se(xs):
    se = statistics.stdev(xs) / len(xs) ** 0.5 if len(xs) > 1 else float("nan")
    return f"{statistics.mean(xs):.3f} ± {se:.3f}"


print("| setting | seeds | learn: / optimum | play: / optimum | fewest reached | policy shift |")
print("|---|---|---|---|---|---|")
for d in sys.argv[2:]:
    runs = [json.load(open(p)) for p in sorted(glob.glob(os.path.join(d, "s*.json")))]
    ratio = [{t["task"]: t["final_test_return"] / optimum[t["task"]] for t in r["tasks"]} for r in runs]
    reached = {t: sum(any(x["task"] == t and x["final_distance_mm"] <= 3.0 for x in r["tasks"]) for r in runs) for t in learn + play}
    config = open(os.path.join(d, "config.json")).read().strip()
    shift = statistics.mean(r["mean_policy_shift"] for r in runs)
    print(f"| `{config}` | {len(runs)} | {mean_se([statistics.mean(x[t] for t in learn) for x in ratio])}"
          f" | {mean_se([statistics.mean(x[t] for t in play) for x in ratio])}"
          f" | {min(reached.values())}/{len(runs)} | {shift:.3f} |")
