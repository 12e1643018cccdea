"""`iap run --from-campaign DIR --index K`: replay one campaign run and check its summary."""

from __future__ import annotations

from pathlib import Path

import typer

from iap.cli.console import new_console
from iap.cli.errors import OptionError, options


@options({"folder": "--from-campaign", "index": "--index", "out_dir": "--out"})
def replay(
    scenario: str | None,
    campaign_dir: Path | None,
    index: int | None,
    out: Path | None,
    no_plots: bool,
    force: bool = False,
) -> None:
    from iap.campaign.replay import replay_run
    from iap.cli.run_cmd import print_outcome

    if campaign_dir is None or index is None:
        raise OptionError("--from-campaign/--index", "both options together", "only one")
    if scenario is not None:
        raise OptionError(
            "SCENARIO", "no scenario with --from-campaign (it is stored there)", scenario
        )
    from iap.campaign.runner import load_campaign
    from iap.cli.run_cmd import out_dir_for_run

    base = load_campaign(Path(campaign_dir)).spec.base  # a replay of this campaign's runs
    default = Path(campaign_dir) / "replay" / f"run-{index}"
    out_dir, replacing = out_dir_for_run(
        out, default, force, (base["name"], base["controller"]["kind"])
    )
    console = new_console(stderr=True)
    if replacing:
        console.print(f"replacing the previous replay in {out_dir}", markup=False)
    console.print(f"replaying run {index} of {campaign_dir} ...")
    r = replay_run(Path(campaign_dir), index, out_dir, plots=not no_plots)
    print_outcome(console, r.summary, Path(out_dir), plots=not no_plots)
    if r.recorded is None:
        console.print(f"run {index} is not recorded in the campaign yet: nothing to compare")
        return
    if r.code_changed:
        console.print(
            "note: the iap source changed since the campaign ran; exact equality is only "
            "expected with the same code"
        )
    if r.mismatches:
        for key, (old, new) in r.mismatches.items():
            console.print(f"  {key}: recorded {old!r}, replayed {new!r}")
        console.print(f"replay differs from the recorded summary in {len(r.mismatches)} fields")
        raise typer.Exit(1)
    console.print(f"replay matches the recorded summary exactly ({len(r.compared)} fields)")
