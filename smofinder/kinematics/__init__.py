"""Forward kinematics of ASF and BVH skeletons, and the mapping of BVH rigs onto the canonical CMU bones."""
