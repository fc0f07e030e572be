"""``shoal agent --ids`` and ``shoal up --vehicles-per-process``: what they accept, refuse, and
how a fleet is split into processes."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from fleet.commands.agent import id_range
from fleet.commands.up import SOLO_PER_CORE, agent_groups, group_argv, group_name, per_process_arg
from tests.conftest import PAPER, ROOT


def test_ids_are_lists_and_ranges():
    assert id_range("v0..v3") == ["v0", "v1", "v2", "v3"]
    assert id_range("auv1,auv3") == ["auv1", "auv3"]
    assert id_range("a1..a2, b, v08..v10") == ["a1", "a2", "b", "v08", "v09", "v10"]


@pytest.mark.parametrize("text, said", [
    ("v0..w3", "same stem"), ("v5..v2", "ends before it starts"), ("v0..v", "same stem"),
    ("v0..v9999", "more than 5000"), ("v1,v1", "named more than once: v1"), (",", "no ids"),
    ("toolongname1", "must be 1-8 characters"),
])
def test_bad_ids_are_refused_saying_why(text, said):
    with pytest.raises(argparse.ArgumentTypeError) as err:
        id_range(text)
    assert said in str(err.value)


def test_a_fleet_is_split_one_per_process_up_to_solo_max_then_one_process_per_core():
    ids = [f"v{i}" for i in range(200)]
    solo = 2 * SOLO_PER_CORE
    assert agent_groups(ids[:solo], "auto", cores=2) == [[v] for v in ids[:solo]]
    assert [len(g) for g in agent_groups(ids[:solo + 1], "auto", cores=2)] == [6, 5]
    groups = agent_groups(ids, "auto", cores=2)
    assert [len(g) for g in groups] == [100, 100] and sum(groups, []) == ids
    assert [len(g) for g in agent_groups(ids[:7], 3)] == [3, 3, 1]
    assert agent_groups(ids[:3], 1) == [["v0"], ["v1"], ["v2"]]
    assert group_name(["v0"]) == "v0" and group_argv(["v0"]) == ["--id", "v0"]
    assert group_name(["v0", "v1"]) == "host+v0" and group_argv(["v0", "v1"]) == ["--ids", "v0,v1"]
    assert per_process_arg("auto") == "auto" and per_process_arg("12") == 12
    for bad in ("0", "x", "1.5", "5001"):
        with pytest.raises(argparse.ArgumentTypeError):
            per_process_arg(bad)


def agent(*argv):
    return subprocess.run([sys.executable, "-m", "fleet.cli", "agent", "-s", str(PAPER), *argv],
                          capture_output=True, text=True, timeout=60, cwd=ROOT, check=False)


def test_agent_ids_not_in_the_scenario_or_with_new_vehicle_flags_exit_2_with_one_line():
    p = agent("--ids", "auv1..auv5")
    assert p.returncode == 2
    assert p.stderr.strip().splitlines()[-1] == ("shoal agent: error: --ids: auv4, auv5 not in "
                                                 f"{PAPER} (auv1, auv2, auv3); a new vehicle is added with "
                                                 "--id and its flags")
    p = agent("--ids", "auv1,auv2", "--path", "helix")
    assert p.returncode == 2 and "--path add one new vehicle: use them with --id, not --ids" in p.stderr
    p = agent("--ids", "auv1,auv2", "--tls", str(ROOT))
    assert p.returncode == 2 and "run the host as a client of its router (--mode client" in p.stderr
    p = agent("--id", "auv1", "--ids", "auv2")
    assert p.returncode == 2 and "not allowed with argument" in p.stderr
