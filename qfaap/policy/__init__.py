"""The QFAAP policy on one frame, and what keeps it safe.

    config        PolicyConfig: every setting of the policy, defined once for every command
    methods       the methods (original, original-sz, qfaap, ...): what each does, and their printed names
    grasp_policy  QfaapPolicy: hand mask -> AQP + PQGD -> network -> zeroing -> grasp (paper Eq. 14-17)
    clearance     the xArm finger pads of an image grasp and their distance to the hand
    tabletop      the table plane and what touches the hand, from depth alone
    frames        the policy on recorded frames (``qfaap run-frames``)
    figures       pictures of one frame: each method's input, quality map and chosen grasp

``from qfaap.policy import PolicyConfig, load_policy`` is the face a notebook uses; the names load on first use,
so reading the settings does not import torch.
"""

from .._faces import lazy_face

_EXPORTS = {
    **dict.fromkeys(["PolicyConfig", "PolicyError", "policy_field", "policy_settings"], ".config"),
    **dict.fromkeys(["METHODS", "METHOD_SPECS", "MethodSpec", "check_methods", "method_label"], ".methods"),
    **dict.fromkeys(["PolicyOutput", "QfaapPolicy", "RobotGrasp", "dilate_mask", "grasp_stroke", "grasp_to_robot",
                     "load_policy", "median_depth", "outputs_summary", "region_max"], ".grasp_policy"),
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_face(__name__, _EXPORTS)
