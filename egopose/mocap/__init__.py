"""Motion capture: readers (BVH, CMU ASF/AMC, envpool-assets EPMOCAP1), joint roles (retargeting onto the humanoid is :mod:`egopose.humanoid.retarget`)."""
