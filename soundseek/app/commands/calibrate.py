"""``soundseek calibrate``: the audio front end's DoA error and the k_θ it gives."""

from __future__ import annotations

from soundseek.app.commands.options import (
    add_run_args,
    build_scenario,
)


def add_parser(sub) -> None:
    from soundseek.app import calibrate

    p = sub.add_parser(
        "calibrate",
        help="the audio front end's DoA error over distances and SNRs: the k_θ and outlier "
        "rate its estimator should use",
    )
    add_run_args(p)
    calibrate.add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from soundseek.app import calibrate

    args.sensing = "audio"
    if args.control_period is None:  # no run: any period that holds a frame
        args.control_period = 5000
    return calibrate.command(build_scenario(args), args)
