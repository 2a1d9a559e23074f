"""A campaign process for the interrupt tests: ``python _campaign_child.py FOLDER N CHUNK SEED DURATION
[--resume]``. Prints ``running``, then runs the campaign into the store at FOLDER; on Ctrl-C prints
the one interrupted line and exits 130 (what the CLI does)."""

import sys

if __name__ == "__main__":
    from hmhs.campaign import CampaignSpec, run_campaign
    from hmhs.campaign.runner import CampaignInterrupted, campaign_store

    folder, n, chunk, seed, duration = sys.argv[1:6]
    spec = CampaignSpec(episodes=int(n), chunk_size=int(chunk), seed=int(seed), duration=float(duration))
    with campaign_store(spec, folder, resume="--resume" in sys.argv) as store:
        try:
            print("running", flush=True)
            run_campaign(spec, store=store)
        except CampaignInterrupted as exc:
            print(exc, flush=True)
            sys.exit(130)
    print("done", flush=True)
