"""The frame tree the recorder, the live view and the ROS 2 node publish follows the mount: a
fixed camera hangs from the base (b_T_c), never from the tool with the hand's e_T_c."""

import numpy as np

from vsd.control.mount import Mount
from vsd.geometry.se3 import hom, rpy_to_rot
from vsd.record import schema as sc

E_T_C = hom(rpy_to_rot(np.radians([0.0, 0.0, 90.0])), [0.0, 0.0, 0.05])
B_T_C = hom(rpy_to_rot(np.radians([180.0, 0.0, 0.0])), [0.5, 0.1, 0.9])
B_T_E = hom(np.eye(3), [0.4, 0.0, 0.3])


def _links(tf):
    """{(parent, child): translation} of a foxglove FrameTransforms, decoded by the independent
    protobuf decoder (mcap-protobuf-support) from its own schema."""
    from types import SimpleNamespace

    from mcap_protobuf.decoder import DecoderFactory

    schema = tf.get_schema()
    decode = DecoderFactory().decoder_for("protobuf", SimpleNamespace(encoding=schema.encoding, name=schema.name,
                                                                      data=schema.data, id=1))
    msg = decode(tf.encode())
    return {(t.parent_frame_id, t.child_frame_id): (t.translation.x, t.translation.y, t.translation.z)
            for t in msg.transforms}


def test_the_camera_parent_follows_the_mount():
    assert Mount("hand", E_T_C).camera_parent()[0] == "tool"
    parent, T = Mount("fixed", E_T_C, B_T_C).camera_parent()
    assert parent == "base" and np.array_equal(T, B_T_C)


def test_recorded_frame_tree_of_a_fixed_camera_hangs_the_camera_from_the_base():
    parent, p_T_c = Mount("fixed", E_T_C, B_T_C).camera_parent()
    links = _links(sc.frame_transforms(1.0, 0, B_T_E, p_T_c, None, None, parent))
    assert ("base", "camera") in links and ("tool", "camera") not in links
    assert np.allclose(links[("base", "camera")], B_T_C[:3, 3])
    hand = _links(sc.frame_transforms(1.0, 0, B_T_E, E_T_C, None, None))
    assert np.allclose(hand[("tool", "camera")], E_T_C[:3, 3]) and ("base", "camera") not in hand


def test_ros2_tf_of_a_fixed_camera_hangs_the_camera_from_the_base():
    from vsd.ros2 import messages as m

    parent, p_T_c = Mount("fixed", E_T_C, B_T_C).camera_parent()
    msg = m.tf_message(0, "cell/", B_T_E, p_T_c, None, parent)
    pairs = {(t.header.frame_id, t.child_frame_id): t.transform.translation for t in msg.transforms}
    assert ("cell/base", "cell/camera") in pairs and ("cell/tool", "cell/camera") not in pairs
    tr = pairs[("cell/base", "cell/camera")]
    assert np.allclose([tr.x, tr.y, tr.z], B_T_C[:3, 3])
