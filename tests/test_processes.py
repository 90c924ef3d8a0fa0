"""The Fast DDS profiles every node of the package starts with (kilobot_sim.nodes.processes): a
service's response writer waits long enough for a new client's reader before it answers."""
import os
import signal
import xml.etree.ElementTree as ET

from kilobot_sim.nodes import run_node
from kilobot_sim.nodes.processes import (PROFILES_FILE, PROFILES_VARIABLE, dds_environment,
                                         fastdds_profiles)

NS = {"dds": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
#: Fast DDS's default max_blocking_time, which rmw_fastrtps uses as the wait for a client's reader
FASTDDS_DEFAULT_S = 0.1


def test_the_service_profile_waits_seconds_for_a_clients_reader():
    root = ET.parse(PROFILES_FILE).getroot()
    profiles = root.findall("dds:profiles/dds:publisher", NS)
    # the profile name rmw_fastrtps looks up for every service's response writer
    assert [p.get("profile_name") for p in profiles] == ["service"]
    wait = profiles[0].find("dds:qos/dds:reliability/dds:max_blocking_time", NS)
    seconds = int(wait.findtext("dds:sec", namespaces=NS)) \
        + int(wait.findtext("dds:nanosec", namespaces=NS)) * 1e-9
    assert seconds == 5.0 and seconds > 10 * FASTDDS_DEFAULT_S
    # nothing else: no default profile that would change every other endpoint
    assert root.find(".//*[@is_default_profile]") is None
    assert [child.tag.split("}")[1] for child in root.find("dds:profiles", NS)] == ["publisher"]


def test_node_processes_get_the_profiles_unless_the_user_named_their_own():
    env = dds_environment({"PATH": "/bin"}, 7)
    assert env[PROFILES_VARIABLE] == str(PROFILES_FILE) and env["ROS_DOMAIN_ID"] == "7"
    for variable in (PROFILES_VARIABLE, "FASTDDS_DEFAULT_PROFILES_FILE"):
        env = dds_environment({variable: "mine.xml"})
        assert env[variable] == "mine.xml"
        assert env.get(PROFILES_VARIABLE, "mine.xml") == "mine.xml"


def test_a_user_default_profiles_file_in_the_working_folder_is_left_to_fast_dds(tmp_path):
    (tmp_path / "DEFAULT_FASTRTPS_PROFILES.xml").write_text("<dds/>")
    env = {}
    fastdds_profiles(env, str(tmp_path))
    assert PROFILES_VARIABLE not in env
    env = {"SKIP_DEFAULT_XML_FILE": "1"}  # Fast DDS skips that file then: ours applies
    fastdds_profiles(env, str(tmp_path))
    assert env[PROFILES_VARIABLE] == str(PROFILES_FILE)


def test_a_node_started_without_the_variable_sets_it_before_rclpy_init(monkeypatch):
    """`ros2 run` starts a node in the user's environment: the node points Fast DDS at the
    profiles itself, before rclpy.init makes its participant."""
    import rclpy

    monkeypatch.delenv(PROFILES_VARIABLE, raising=False)
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE", raising=False)
    seen, init = {}, rclpy.init

    def recording_init(*args, **kwargs):
        seen["at init"] = os.environ.get(PROFILES_VARIABLE)
        return init(*args, **kwargs)

    monkeypatch.setattr(rclpy, "init", recording_init)
    # run_node ends by ignoring further Ctrl-C (a node's last moments): not in this process
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGHUP)}
    try:
        assert run_node("probe", "a probe", lambda opts, cleanup: None, args=["probe"]) == 0
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert seen["at init"] == str(PROFILES_FILE)
