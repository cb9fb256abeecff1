"""The table of table.sh: shared runs on one task set (one JSON per set and seed) beside
fig6-1500's per-task and all-task shared rows."""
import glob, json, os, sys

work, fig6 = sys.argv[1], sys.argv[2]
results = json.load(open(fig6))["results"]["tasks"]
optimum = {t: r["optimum_return"] for t, r in results.items()}
learn = [f"T{i}" for i in range(8)]
play = [f"T{i}" for i in range(8, 12)]


def row(label, finals, distances):
    cells = [label]
    for tasks in (learn, play):
        if not all(t in finals and finals[t] for t in tasks):
            cells += ["–", "–"]
            continue
        ratio = sum(sum(finals[t]) / len(finals[t]) / optimum[t] for t in tasks) / len(tasks)
        fewest = min(sum(d <= 3.0 for d in distances[t]) for t in tasks)
        runs = max(len(distances[t]) for t in tasks)
        cells += [f"{ratio:.2f}", f"{fewest}/{runs}"]
    return "| " + " | ".join(cells) + " |"


def from_fig6(protocol):
    finals = {t: [c[-1][1] for c in r[f"{protocol}_test"]] for t, r in results.items()}
    distances = {t: r[f"{protocol}_final_distance_mm"] for t, r in results.items()}
    return finals, distances


def shared(name):
    finals, distances = {}, {}
    for path in sorted(glob.glob(os.path.join(work, f"{name}-*.json"))):
        for t in json.load(open(path))["tasks"]:
            finals.setdefault(t["task"], []).append(t["final_test_return"])
            distances.setdefault(t["task"], []).append(t["final_distance_mm"])
    return finals, distances


print("| protocol | learn: / optimum | learn: fewest reached | play: / optimum | play: fewest reached |")
print("|---|---|---|---|---|")
print(row("per task (fig6-1500)", *from_fig6("ppo")))
print(row("shared over the learn set (8 tasks)", *shared("learn")))
print(row("shared over the play set (4 tasks)", *shared("play")))
print(row("shared over all 12 tasks (fig6-1500)", *from_fig6("ppo_shared")))
