"""The shard options of ``fly`` / ``demo`` and ``gcs-swarm shard`` refuse what cannot work at
once, naming the flag (issue 24); the endpoints share out into contiguous slices."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_swarm.cli import main
from gcs_swarm.errors import LinkError
from gcs_swarm.shard import split_endpoints

DEMO = str(Path(__file__).resolve().parents[1] / "missions" / "quick_demo.yaml")


def test_remote_shards_need_a_count_and_no_connect(capsys):
    assert main(["fly", DEMO, "--zenoh-listen", "tcp/0.0.0.0:7447"]) == 2
    assert "say how many with --shards K" in capsys.readouterr().err
    assert main(["fly", DEMO, "--shards", "2", "--zenoh", "tcp/10.0.0.1:7447",
                 "--connect", "udp://127.0.0.1:14540-14549"]) == 2
    assert "give one or the other" in capsys.readouterr().err
    assert main(["fly", DEMO]) == 2
    assert "--connect" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["demo", DEMO, "--shards", "-1"])
    assert "shards must be 0-256" in capsys.readouterr().err


def test_a_shard_must_be_told_where_the_controller_is(capsys):
    assert main(["shard", "--id", "0", "--connect", "udp://127.0.0.1:14540"]) == 2
    assert "--zenoh tcp/HOST:PORT" in capsys.readouterr().err


def test_endpoints_share_out_in_slices_and_a_shard_owns_whole_links():
    assert split_endpoints(["udp://127.0.0.1:14540-14544"], 2) == [
        ["udp://127.0.0.1:14540", "udp://127.0.0.1:14541", "udp://127.0.0.1:14542"],
        ["udp://127.0.0.1:14543", "udp://127.0.0.1:14544"]]
    with pytest.raises(LinkError, match="only 1 endpoint"):
        split_endpoints(["udpin://0.0.0.0:14550"], 2)


def test_a_bad_zenoh_endpoint_is_named():
    from gcs_swarm.shard.transport import zenoh_config

    with pytest.raises(LinkError, match="expected PROTO/HOST:PORT"):
        zenoh_config(connect=["10.0.0.1:7447"])
