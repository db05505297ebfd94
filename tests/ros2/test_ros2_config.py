"""``[ros2]``: opt-in, a ROS namespace derived from the daemon's name, bad values named by key."""

import pytest

from vsd.config import load_config
from vsd.errors import ConfigError


def test_off_by_default_with_a_namespace_from_the_name():
    assert load_config(None).ros2.enabled is False
    r = load_config(None, {"name": "cell-a-r1", "ros2": {"enabled": True, "domain_id": 7}}).ros2
    assert (r.enabled, r.domain_id, r.namespace, r.node_name) == (True, 7, "/cell_a_r1", "vsd")


@pytest.mark.parametrize("section, key", [
    ({"namespace": "cell-a"}, "ros2.namespace"),
    ({"namespace": "/cell a"}, "ros2.namespace"),
    ({"node_name": "my-node"}, "ros2.node_name"),
    ({"domain_id": 300}, "ros2.domain_id"),
    ({"rate_hz": 60.0}, "ros2.rate_hz"),  # above telemetry.state_rate_hz (50)
    ({"image_rate_hz": -1.0}, "ros2.image_rate_hz"),
    ({"topics": []}, "ros2.topics"),
])
def test_bad_values_name_their_key(section, key):
    with pytest.raises(ConfigError) as err:
        load_config(None, {"ros2": dict(section, enabled=True)})
    assert err.value.key == key
