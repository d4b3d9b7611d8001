"""``sprl enjoy``: watch a run's policy, write a GIF / MP4 and print each episode's outcome."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from sprlcli.cli_types import path
from sprlcli.limits import MAX_VIDEO_EPISODES

err = Console(stderr=True, soft_wrap=True)


def enjoy(
    run_dir: Annotated[
        Path, typer.Argument(help="A run directory written by sprl train.", parser=path)
    ],
    video: Annotated[Path, typer.Option(help="Video to write: a .gif or .mp4 file.", parser=path)],
    checkpoint: Annotated[
        int | None,
        typer.Option(help="Iteration of a kept checkpoint. \\[default: the final model]"),
    ] = None,
    context: Annotated[
        list[float] | None,
        typer.Option(
            help="Play this context (repeat once per dimension: --context -3 --context 0.5)."
        ),
    ] = None,
    target: Annotated[
        str | None,
        typer.Option(help="Draw the contexts from this named target. \\[default: the run's]"),
    ] = None,
    episodes: Annotated[
        int, typer.Option(min=1, max=MAX_VIDEO_EPISODES, help="Episodes to play.")
    ] = 1,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the contexts and the env.")] = 0,
    frame_skip: Annotated[
        int,
        typer.Option(min=1, help="Record every K-th step (and the last): shorter, smaller videos."),
    ] = 1,
    json_out: Annotated[bool, typer.Option("--json", help="Print the episodes as JSON.")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --video file.")] = False,
) -> None:
    """Watch a run's policy act: write a video and print each episode's return and success."""
    from sprlcli.output import emit
    from sprlcli.particles_io import check_writable
    from sprlcli.video import VideoWriter, check_video_path
    from sprlcli.watch import episode_contexts, load_policy, make_render_env, play

    check_video_path(video)  # before the (slow) agent load
    check_writable(video, "--video", overwrite)
    policy = load_policy(run_dir, checkpoint)
    try:
        contexts = episode_contexts(policy, context, target, episodes, seed)
        env = make_render_env(policy)
        try:
            # Real time: a recorded frame stands for frame_skip env steps.
            fps = (env.metadata.get("render_fps") or 30) / frame_skip
            with VideoWriter(video, fps) as writer:
                played = play(
                    env,
                    policy.act,
                    contexts,
                    policy.session.env.gamma,
                    seed,
                    writer.append,
                    policy.cfg.env.name,
                    frame_skip,
                )
        finally:
            env.close()
    finally:
        policy.close()
    names = policy.session.env.context_space.names
    if json_out:
        rows = [e.as_dict(names) for e in played]
        emit(json.dumps({"video": str(video), "model": policy.model, "episodes": rows}))
    else:
        for i, e in enumerate(played, 1):
            ctx = ", ".join(f"{n}={v:.3g}" for n, v in zip(names, e.context, strict=True))
            print(
                f"episode {i}: context ({ctx}): return {e.ret:.4g}, discounted return "
                f"{e.discounted_return:.4g}, success {'yes' if e.success else 'no'}, "
                f"{e.length} steps"
            )
        err.print(f"wrote {video} ({writer.frames} frames at {fps:g} fps, {policy.model})")
