"""A campaign process for the interrupt tests: ``python _campaign_child.py FOLDER N CHUNK SEED DURATION
[--resume]``. Prints ``running``, then runs the campaign into the store at FOLDER; on Ctrl-C prints
the one interrupted line and exits 130 (what the CLI does).

Each chunk write is paced (a pause before it; the results are untouched): the campaign itself takes
about 0.2 s once numba's kernels are compiled, so without the pause it could finish between the
test's "still running" check and its SIGINT, and the test would see a normal exit."""

import sys
import time

from hmhs.examples.intersection import IntersectionParams

PAPER = IntersectionParams()  # the paper's intersection (Sec. VIII): the campaign's model

if __name__ == "__main__":
    from hmhs.campaign import CampaignSpec, run_campaign
    from hmhs.campaign.runner import CampaignInterrupted, campaign_store
    from hmhs.campaign.store import ChunkStore

    PACE_S = 0.5
    _write = ChunkStore.write

    def paced_write(self, index, chunk):
        time.sleep(PACE_S)
        return _write(self, index, chunk)

    ChunkStore.write = paced_write

    folder, n, chunk, seed, duration = sys.argv[1:6]
    spec = CampaignSpec(params=PAPER, episodes=int(n), chunk_size=int(chunk), seed=int(seed),
                        duration=float(duration))
    from hmhs.app.runs import stop_on_signals

    # numba's kernels compiled (or loaded from its cache) before "running": an interrupt inside a
    # compile can crash numba itself (seen: a RuntimeError from its cache writer, once a segfault),
    # which is not what these tests are about
    run_campaign(CampaignSpec(params=PAPER, episodes=2, chunk_size=2, seed=int(seed),
                              duration=float(duration)))
    # the commands' signal handling (hmhs.app.runs.stop_on_signals), around the whole campaign
    with stop_on_signals(), campaign_store(spec, folder, resume="--resume" in sys.argv) as store:
        try:
            print("running", flush=True)
            run_campaign(spec, store=store)
        except CampaignInterrupted as exc:
            print(exc, flush=True)
            sys.exit(130)
    print("done", flush=True)
