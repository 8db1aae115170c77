"""The GCS's MAVLink signing cost in instructions (deterministic on a loaded machine): one 1000-rover
signed inbox captured from bench/gcs_hotpath.py --secure (a mission tick's Station.feed_batch), then
fed N times to the signed walk (fresh signing state each time), or 1000 signed setpoints packed N times.

    python bench/signing_cost.py capture /tmp/signed.pkl
    valgrind --tool=callgrind --collect-atstart=no --toggle-collect=functools_reduce \\
        python bench/signing_cost.py in /tmp/signed.pkl --reps 10      # "Collected" / 10 = per batch
    ... in / nosig (the walk without signature checks) / out (1000 signed setpoints)

Run the same file with another tree's python (cd /tmp; /work/main/.venv/bin/python
/work/wt/<name>/bench/signing_cost.py in ...) for its A/B. Only the reps are collected (they run inside
functools.reduce, the toggle). The heap is frozen first, as `gcs run` at mission start. Ends with one
JSON line (process time per rep: meaningful only on an idle machine).
"""

from __future__ import annotations

import argparse
import copy
import functools
import gc
import json
import pickle
import sys
import time
from pathlib import Path

import numpy as np

KEY = bytes(range(1, 33))  # gcs_hotpath.py --secure's


def capture(path: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import gcs_hotpath as gh

    from gcs.station import Station

    got, real = [], Station.feed_batch

    def feed_batch(self, links, datas, now):
        if self.fleet.mission_start_s is not None and len(got) < 4:
            got.append((list(links), list(datas), copy.deepcopy(self.signing.streams), self.signing.timestamp))
            self._sig = (len(self.codecs), self.codecs[0].system_id, self.codecs[0].component_id,
                         self.signing.link_id, sorted(self.codecs[0].accept_targets))
        return real(self, links, datas, now)

    Station.feed_batch = feed_batch
    stations = []
    real_setup = gh.setup
    gh.setup = lambda *a: (r := real_setup(*a), stations.append(r[1]))[0]
    gh.run(1000, 6, None, 1, secure=True)
    n, sysid, comp, link_id, targets = stations[0]._sig
    path.write_bytes(pickle.dumps({"batches": got, "n": n, "sysid": sysid, "comp": comp, "link_id": link_id,
                                   "targets": targets}))
    print(json.dumps({"bench": "signing_cost", "captured": len(got), "samples": len(got[0][0])}))


def measure(what: str, path: Path, reps: int) -> None:
    import protocols.codec.batch_walk as bw
    from protocols.codec import MavCodec, Signing
    from protocols.codec.setpoint_rows import SetpointPacker

    cap = pickle.loads(path.read_bytes())
    sg = Signing(KEY, link_id=cap["link_id"])
    codecs = [MavCodec(system_id=cap["sysid"], component_id=cap["comp"], datagrams=True, signing=sg,
                       signing_space=i, accept_targets=set(cap["targets"])) for i in range(cap["n"])]
    links, datas, streams, ts = cap["batches"][0]
    if what == "nosig":
        def no_checks(codecs, links, datas, joined, buf, groups, cur, rest, out, spaces=False):
            for k in rest:
                out[k] = codecs[links[k]].feed(datas[k][int(cur[k]):])
            return groups
        bw._signatures = no_checks
    packer = SetpointPacker()
    fwd, yr = np.full(cap["n"], 0.5), np.full(cap["n"], 0.1)
    targets = [k % 250 + 1 for k in range(cap["n"])]

    def once(*_):
        if what == "out":
            packer.pack(codecs, targets, fwd, yr, 1234, same=True)
        else:
            sg.streams, sg.timestamp = copy.copy(streams), ts
            bw.feed_inbox(codecs, links, datas, False, True, None)

    once()
    once()
    gc.collect()
    gc.freeze()
    t = time.process_time()
    functools.reduce(once, range(reps), None)
    us = (time.process_time() - t) / max(reps, 1) * 1e6
    print(json.dumps({"bench": "signing_cost", "what": what, "reps": reps, "us_per_rep": round(us, 1),
                      "samples": len(datas)}))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=["capture", "in", "nosig", "out"])
    p.add_argument("file", type=Path)
    p.add_argument("--reps", type=int, default=10)
    a = p.parse_args(argv)
    if a.what == "capture":
        capture(a.file)
    else:
        measure(a.what, a.file, a.reps)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
