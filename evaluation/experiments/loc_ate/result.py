"""The experiment's result: all episodes with their settings, the per-preset summary
(means, medians, the target checks) and its tables."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from evaluation.experiments.loc_ate.episode import EpisodeAte


@dataclass
class LocalizationAteResult:
    """All episodes plus the settings that produced them."""

    settings: dict[str, Any]
    episodes: list[EpisodeAte] = field(default_factory=list)

    def methods(self) -> list[str]:
        """Method names in table order."""
        seen: list[str] = []
        for e in self.episodes:
            for m in e.ate:
                if m not in seen:
                    seen.append(m)
        return seen

    def summary(self) -> list[dict[str, Any]]:
        """Per preset: mean/median ATE per method and the issue's target checks."""
        rows = []
        for preset in dict.fromkeys(e.preset for e in self.episodes):
            eps = [e for e in self.episodes if e.preset == preset]
            row: dict[str, Any] = {"preset": preset, "episodes": len(eps)}
            for m in self.methods():
                vals = np.array([e.ate[m] for e in eps if m in e.ate])
                al = np.array([e.ate_aligned[m] for e in eps if m in e.ate_aligned])
                row[f"{m}_mean"] = float(vals.mean())
                row[f"{m}_median"] = float(np.median(vals))
                row[f"{m}_aligned_mean"] = float(al.mean())
            c = np.array([e.ate["pose_graph"] for e in eps])
            b = np.array([e.ate[f"icp_{e.backend}"] for e in eps])
            row["backend"] = eps[0].backend
            a = np.array([e.ate["dead_reckoning"] for e in eps])
            row["graph_over_dr"] = float(c.mean() / a.mean())
            row["episodes_graph_worse_than_icp_10pct"] = int(np.sum(c > 1.1 * b))
            for m in self.methods():
                if m.startswith("pose_graph_out"):
                    o = np.array([e.ate[m] for e in eps])
                    row[f"{m}_over_clean"] = float(o.mean() / c.mean())
                    row[f"{m}_max_episode_ratio"] = float(np.max(o / np.maximum(c, 1e-9)))
            rows.append(row)
        return rows

    def to_markdown(self) -> str:
        """The results table (Markdown)."""
        ms = self.methods()
        lines = [
            "| preset | episodes | " + " | ".join(ms) + " |",
            "| --- | --- | " + " | ".join("---" for _ in ms) + " |",
        ]
        for row in self.summary():
            cells = [f"{row[f'{m}_mean']:.3f} ({row[f'{m}_median']:.3f})" for m in ms]
            lines.append(f"| {row['preset']} | {row['episodes']} | " + " | ".join(cells) + " |")
        lines.append("")
        lines.append("SE(2)-aligned ATE, mean:")
        lines.append("")
        lines.append("| preset | " + " | ".join(ms) + " |")
        lines.append("| --- | " + " | ".join("---" for _ in ms) + " |")
        for row in self.summary():
            cells = [f"{row[f'{m}_aligned_mean']:.3f}" for m in ms]
            lines.append(f"| {row['preset']} | " + " | ".join(cells) + " |")
        lines.append("")
        lines.append(
            "| preset | (b) = odometry backend | (c)/(a) | episodes (c) > 1.1·(b) "
            "| outliers / clean (mean; worst episode) |"
        )
        lines.append("| --- | --- | --- | --- | --- |")
        for row in self.summary():
            outs = "; ".join(
                f"{m.removeprefix('pose_graph_out')} %: {row[f'{m}_over_clean']:.2f} "
                f"({row[f'{m}_max_episode_ratio']:.2f})"
                for m in ms
                if m.startswith("pose_graph_out")
            )
            lines.append(
                f"| {row['preset']} | icp_{row['backend']} | {row['graph_over_dr']:.3f} | "
                f"{row['episodes_graph_worse_than_icp_10pct']} / {row['episodes']} | {outs} |"
            )
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        """JSON-serialisable dict (``format_version`` 1)."""
        return {
            "format_version": 1,
            "settings": self.settings,
            "summary": self.summary(),
            "episodes": [asdict(e) for e in self.episodes],
        }
