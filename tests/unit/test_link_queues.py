"""Every session the runtime opens queues up to 16 batches per link for the data and control
priorities (Zenoh's default is 2): a subscriber starved of CPU for a moment must not make
the router drop the small state messages bound for it (docs/reliability.md: in the same
5-minute soak, ~1300 small messages were missing from the recording with the default
queues, none with 16 batches).
"""

from __future__ import annotations

import json

import zenoh

from duav.runtime.zsession import TX_QUEUE_BATCHES, make_config


def test_the_runtime_config_sets_the_link_queues_and_opens() -> None:
    cfg = make_config("peer", ["tcp/127.0.0.1:0"])
    sizes = json.loads(cfg.get_json("transport/link/tx/queue/size"))
    assert sizes["data"] == TX_QUEUE_BATCHES["data"] == 16
    assert sizes["data_high"] == 16 and sizes["data_low"] == 2
    zenoh.open(cfg).close()
