"""A --zenoh-config file decides the session; command defaults never override it."""

import argparse
import json

from imrisk.ops.busargs import bus_config


def ns(**kw):
    base = dict(mode=None, listen=None, connect=None, zenoh_config=None)
    return argparse.Namespace(**(base | kw))


def test_config_file_wins_over_command_defaults(tmp_path):
    f = tmp_path / "r.json5"
    f.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:33379"] } }')
    cfg = bus_config(ns(zenoh_config=str(f)), mode="router", listen=("tcp/127.0.0.1:7447",))
    z = cfg.to_zenoh()
    assert json.loads(z.get_json("listen/endpoints")) == ["tcp/127.0.0.1:33379"]
    assert json.loads(z.get_json("mode")) == "router"


def test_explicit_flags_still_override_the_file(tmp_path):
    f = tmp_path / "c.json5"
    f.write_text('{ mode: "peer" }')
    z = bus_config(ns(zenoh_config=str(f), mode="client", connect=["tcp/127.0.0.1:7450"])).to_zenoh()
    assert json.loads(z.get_json("mode")) == "client"
    assert json.loads(z.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7450"]


def test_without_a_file_a_connect_only_component_is_a_client():
    assert bus_config(ns(connect=["tcp/127.0.0.1:7447"])).mode == "client"
    assert bus_config(ns(listen=["tcp/127.0.0.1:7447"])).mode == "peer"
