import numpy as np

from hps_core.body.skeleton import JOINT_INDEX as J
from hps_core.imu.contacts import ContactConfig, detect_foot_contacts, detect_sitting
from hps_core.synth.demo_scene import seated_pose


def stance_and_swing(frames=60):
    """Left foot planted; the right leg lifts its foot off the ground and back in the middle."""
    pose = np.zeros((frames, 24, 3))
    lift = np.sin(np.linspace(0, np.pi, frames)) ** 2
    lift[: frames // 4] = 0
    lift[-frames // 4 :] = 0
    pose[:, J["right_hip"], 0] = -0.8 * lift
    pose[:, J["right_knee"], 0] = 1.4 * lift
    return pose, lift


def test_planted_and_swinging_feet(capsule_body):
    m = capsule_body
    pose, lift = stance_and_swing()
    trans = np.tile(m.rest_joints[0], (len(pose), 1))
    c = detect_foot_contacts(m, pose, trans, fps=30.0)
    assert c[:, 0].all() and c[:, 1].all()  # left heel and toe stay down
    # The heel leaves the ground before the toe does.
    assert not c[lift > 0.3, 2].any() and not c[lift > 0.7, 3].any()
    assert c[:12, 2:].all() and c[48:, 2:].all()  # down again once the swing is over


def test_a_foot_sliding_fast_is_not_in_contact(capsule_body):
    m = capsule_body
    frames = 30
    pose = np.zeros((frames, 24, 3))
    trans = np.tile(m.rest_joints[0], (frames, 1))
    trans[:, 1] -= np.arange(frames) * 0.05  # 1.5 m/s at 30 fps: gliding, not standing
    c = detect_foot_contacts(m, pose, trans, fps=30.0)
    assert not c.any()
    assert detect_foot_contacts(m, pose, trans, fps=30.0, config=ContactConfig(speed_tol=2.0)).all()


def test_sitting_needs_folded_legs_and_a_still_pelvis(anny_body):
    m = anny_body
    frames = 40
    seated = seated_pose(m.rest_joints)
    # Feet drawn in under the seat: with the paper's δ1 = 0.66, a 90-degree knee sits on
    # the threshold (heel-pelvis distance 0.66 of standing, for Anny).
    seated[[J["left_knee"], J["right_knee"]], 0] = np.radians(115)
    w = np.clip((np.arange(frames) - 10) / 10, 0, 1)[:, None, None]  # stand, sit down, stay seated
    pose = w * seated[None]
    trans = np.tile([0.0, 0.0, 0.9], (frames, 1))
    trans[:20, 2] -= np.linspace(0, 0.4, 20)  # the pelvis lowers while sitting down
    trans[20:, 2] = trans[19, 2]
    s = detect_sitting(m, pose, trans)
    assert not s[:10].any()
    assert s[24:].all()
    # Same legs, but the pelvis glides: a squat walk is not sitting.
    moving = trans.copy()
    moving[:, 0] += np.arange(frames) * 0.01
    assert not detect_sitting(m, pose, moving).any()
