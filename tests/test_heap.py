"""ops/heap.settle: a service's start-up state leaves the cyclic collector's generations,
and what is dropped later is still freed. In a child process: settling freezes that
process's whole heap, which a test process must not do to itself."""

import subprocess
import sys

CHILD = r"""
import gc, json, weakref
import imrisk.consumers.core.predictor, imrisk.schemas.columnar, zenoh  # a predictor's imports
from imrisk.ops import heap

class Box:
    pass

kept, dropped = Box(), Box()
gone = weakref.ref(dropped)
tracked = len(gc.get_objects())
frozen = heap.settle()
after = len(gc.get_objects())
del dropped  # frozen, then dropped: reference counting frees it
young = [[i] for i in range(2000)]  # made after settling: collected as before
gc.collect()
print(json.dumps({"tracked": tracked, "frozen": frozen, "after": after, "freed": gone() is None,
                  "walked_after": len(gc.get_objects()), "young": len(young)}))
"""


def test_settle_freezes_start_up_state_and_still_frees_what_is_dropped():
    import json
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=120, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["tracked"] > 20_000  # numpy, pyarrow, river, zenoh, imrisk: what every full pass walked
    assert r["frozen"] >= 0.9 * r["tracked"]  # now in the permanent generation
    assert r["after"] < 100  # what the collector still walks right after settling
    assert r["freed"]  # frozen is not leaked: a dropped object is freed by its refcount
    # objects made after settling are the collector's again (and only they)
    assert 2000 <= r["walked_after"] < 2000 + 0.1 * r["tracked"]
