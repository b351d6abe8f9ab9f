"""``palpate train``: a scripted training session through the real simulator and scorer, headless."""

from __future__ import annotations

import json

from app.commands._common import seed_arg


def register(sub) -> None:
    p = sub.add_parser(
        "train",
        help="play a scripted training session (grasps and marks) and score it",
        description=(
            "Play a training scenario without the window: grasp once at each --palpate position "
            "(the simulated jaw on the scenario's hidden tissue, through the feedback pipeline), "
            "then mark the --mark positions and score them as Reveal & score does (hits, misses, "
            "false marks, localisation error, time). The score is stored in the library under "
            "--trainee. Time is simulated: one grasp cycle per palpation. For demos, tests and "
            "comparing scoring rules."
        ),
    )
    p.add_argument("--scenario", required=True, metavar="NAME",
                   help="shipped scenario (liver-tumour, bowel-tumour, artery-under-fat, "
                        "breast-carcinoma) or a scenario TOML file")
    p.add_argument("--trainee", required=True, metavar="NAME", help="the trainee's name")
    p.add_argument("--palpate", default="", metavar="X,Y;X,Y;...",
                   help="grasp positions in tissue coordinates, mm, in order (default: none)")
    p.add_argument("--mark", default="", metavar="X,Y;...",
                   help="where the trainee marks a suspected inclusion, mm (default: none)")
    p.add_argument("--seed", type=seed_arg, default=0, metavar="N",
                   help="the simulator's noise seed (default 0)")
    p.add_argument("--json", action="store_true", help="print JSON (see docs/cli.md)")
    p.set_defaults(handler=run)


def run(args) -> int:
    import sys

    from app.library.store import Library, trainee_name
    from app.training import parse_points, play_scripted_session

    trainee = trainee_name(args.trainee)
    palpations = parse_points(args.palpate, "--palpate")
    marks = parse_points(args.mark, "--mark")
    score, felt = play_scripted_session(args.scenario, palpations, marks, seed=args.seed)
    stored = True
    try:
        with Library() as lib:
            lib.add_score(trainee, score.as_dict(), via="train")
    except Exception as exc:  # noqa: BLE001 - the score is printed all the same
        stored = False
        print(f"palpate train: warning: score not stored in the library: "
              f"{' '.join(str(exc).split())}", file=sys.stderr)
    if args.json:
        print(json.dumps({"trainee": trainee, **score.as_dict(),
                          "palpations": [f.as_dict() for f in felt], "stored": stored}))
        return 0
    for k, f in enumerate(felt):
        stiff = "-" if f.stiffest_kpa is None else f"{f.stiffest_kpa:.1f} kPa at {f.stiffest_taxel}"
        print(f"grasp {k + 1} at ({f.x_mm:g}, {f.y_mm:g}) mm: {f.contact_taxels} taxels in contact, "
              f"{f.max_grasp_force_n:.1f} N, stiffest {stiff}"
              + (", stiffer than measurable" if f.stiffer_than_measurable else "")
              + (", STIFF SPOT alert" if f.stiff_spot_alert else ""))
    err = score.localisation_error_mm
    print(f"{trainee} on {score.scenario}: hits {score.hits}, misses {score.misses}, false marks "
          f"{score.false_marks}, localisation error {'-' if err != err else f'{err:.1f} mm'}, "
          f"time {score.time_taken_s:.1f} s, {score.grasps} grasps"
          + ("" if stored else " (not stored)"))
    return 0
