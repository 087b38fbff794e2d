"""``semreg sim record``: a simulated exploration episode written as a ROS bag.

:func:`record_episode` runs the same episode as ``semreg map --house-seed`` (the explorer
drives the agent from the online mapper's pose, so the mapper runs too) and writes every
observation with :class:`~semreg.ros.writer.BagWriter`: colour, depth registered to it,
camera info, the reported odometry (``reported_pose``, odom → base_link) and the true pose on
its own topic. The bag replays in Foxglove or RViz and maps again with ``semreg map --bag``.

It runs a whole simulated episode, so it lives with the experiments (the library packages
never import ``evaluation``); the ``ros`` extra provides the writer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from semreg.errors import ConfigError, RosError
from semreg.geometry import Intrinsics
from semreg.ros.writer import BagWriter


@dataclass
class RecordResult:
    """The bag written (``path``), its ``frames``, the direct run's ``episode`` (an
    :class:`evaluation.episodes.EpisodeResult`, its mapper included) and the simulator's
    reported ``odometry`` (frames, 3) it stepped on (base-frame deltas; the bag carries their
    integral as poses, which a reader differences back to within ~1e-14)."""

    path: Path
    frames: int
    episode: Any
    odometry: Any = None


def record_episode(
    out: str | Path,
    house_seed: int,
    steps: int = 500,
    *,
    noise: str = "none",
    localization: str = "pose_graph",
    fusion: str = "dirichlet",
    image_size: int = 128,
    seed: int = 0,
    rate_hz: float = 10.0,
    storage: str = "mcap",
    color_format: str = "rgb8",
    depth_format: str = "32FC1",
    classifier: Any = None,
    progress: Callable[[int, int], None] | None = None,
) -> RecordResult:
    """Run episode ``house_seed`` for ``steps`` observations and write it to the bag ``out``
    (a folder for ROS 2, a ``.bag`` file for ``storage="ros1"``; it must not exist).

    Frame ``t`` is stamped ``1 + t / rate_hz`` seconds. ``noise`` / ``localization`` /
    ``fusion`` / ``image_size`` / ``seed`` as :func:`evaluation.episodes.run_episode`.
    The default ``rgb8`` + ``32FC1`` keep every pixel exactly, so mapping the bag repeats
    the direct run. Raises :class:`RosError` / :class:`ConfigError` before writing.
    """
    from evaluation.episodes import run_episode

    if not rate_hz > 0:
        raise ConfigError(f"rate_hz must be positive, got {rate_hz}")
    # The episode runner's camera: square, 90 degrees wide (EpisodeSpec's default).
    k = Intrinsics.from_hfov(image_size, image_size, 90.0)
    writer = BagWriter(
        out, k, storage=storage, color_format=color_format, depth_format=depth_format
    )

    odometry: list[Any] = []

    def on_step(obs: Any, state: Any) -> None:
        writer.write_observation(dict(obs), 1.0 + int(obs["step"]) / rate_hz)
        odometry.append(np.asarray(obs["odometry"], dtype=np.float64).copy())

    try:
        episode = run_episode(
            house_seed,
            steps=steps,
            fusion=fusion,
            noise=noise,
            localization=localization,
            image_size=image_size,
            seed=seed,
            classifier=classifier,
            progress=progress,
            on_step=on_step,
        )
    except BaseException:
        writer.abort()
        raise
    frames = writer.num_frames
    if frames == 0:
        writer.abort()
        raise RosError(f"episode {house_seed} produced no frames; nothing written to {out}")
    return RecordResult(
        path=writer.close(), frames=frames, episode=episode, odometry=np.stack(odometry)
    )
