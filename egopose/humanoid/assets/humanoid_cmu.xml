<mujoco model="egopose_humanoid">
  <!-- Built by egopose.humanoid.builder: the rules are in docs/humanoid.md. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0022222222" integrator="implicitfast"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <default>
    <joint armature="0.01" damping="0" stiffness="0"/>
    <geom contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001" density="1000" rgba="0.8 0.6 0.4 1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="plane" size="50 50 0.1" material="grid" contype="0" conaffinity="1"/>
    <body name="Hips" pos="0 0 0.940716">
      <freejoint name="Hips"/>
      <geom name="Hips" type="capsule" fromto="0.0473733 0.0769372 -0.101297 0.0473733 -0.0736894 -0.101297" size="0.08091"/>
      <body name="LeftUpLeg" pos="0.0473733 0.0769372 -0.101297">
        <joint name="LeftUpLeg_x" type="hinge" axis="1 0 0" limited="false"/>
        <joint name="LeftUpLeg_z" type="hinge" axis="0 0 1" limited="false"/>
        <joint name="LeftUpLeg_y" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="LeftUpLeg" type="capsule" fromto="0 0.0109236 -0.0300125 0 0.127259 -0.34964" size="0.06388"/>
        <body name="LeftLeg" pos="0 0.138182 -0.379653">
          <joint name="LeftLeg" type="hinge" axis="-0 0.939693 0.34202" limited="true" range="-0.1745 2.8798"/>
          <geom name="LeftLeg" type="capsule" fromto="0 0.00757373 -0.0208086 0 0.137048 -0.376537" size="0.04429"/>
          <body name="LeftFoot" pos="0 0.144622 -0.397346">
            <joint name="LeftFoot_y" type="hinge" axis="0 1 0" limited="false"/>
            <joint name="LeftFoot_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="LeftFoot_z" type="hinge" axis="0 0 1" limited="false"/>
            <geom name="LeftFoot" type="box" pos="0.07783 0.00444895 -0.0143526" size="0.120415 0.0383263 0.0313865"/>
            <site name="foot_l_end" pos="0.198245 0.0088979 -0.0244467" size="0.01" rgba="0 1 0 0.5"/>
          </body>
        </body>
      </body>
      <body name="RightUpLeg" pos="0.0473733 -0.0736894 -0.101297">
        <joint name="RightUpLeg_x" type="hinge" axis="1 0 0" limited="false"/>
        <joint name="RightUpLeg_z" type="hinge" axis="0 0 1" limited="false"/>
        <joint name="RightUpLeg_y" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="RightUpLeg" type="capsule" fromto="0 -0.0109236 -0.0300125 0 -0.132588 -0.364283" size="0.06388"/>
        <body name="RightLeg" pos="0 -0.143512 -0.394295">
          <joint name="RightLeg" type="hinge" axis="0 0.939693 -0.34202" limited="true" range="-0.1745 2.8798"/>
          <geom name="RightLeg" type="capsule" fromto="0 -0.00757373 -0.0208086 0 -0.13739 -0.377476" size="0.04429"/>
          <body name="RightFoot" pos="0 -0.144964 -0.398285">
            <joint name="RightFoot_y" type="hinge" axis="0 1 0" limited="false"/>
            <joint name="RightFoot_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="RightFoot_z" type="hinge" axis="0 0 1" limited="false"/>
            <geom name="RightFoot" type="box" pos="0.079573 -0.00464905 -0.0149023" size="0.122158 0.0383263 0.0319363"/>
            <site name="foot_r_end" pos="0.201731 -0.00929809 -0.0255462" size="0.01" rgba="0 1 0 0.5"/>
          </body>
        </body>
      </body>
      <body name="LowerBack" pos="0 0 0">
        <joint name="LowerBack_x" type="hinge" axis="1 0 0" limited="false"/>
        <joint name="LowerBack_z" type="hinge" axis="0 0 1" limited="false"/>
        <joint name="LowerBack_y" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="LowerBack" type="capsule" fromto="-0.00545761 0.0518996 0.0574489 -0.00545761 -0.0503039 0.0574489" size="0.08517"/>
        <body name="Spine" pos="-0.0109152 0.00159568 0.114898">
          <joint name="Spine_x" type="hinge" axis="1 0 0" limited="false"/>
          <joint name="Spine_z" type="hinge" axis="0 0 1" limited="false"/>
          <joint name="Spine_y" type="hinge" axis="0 1 0" limited="false"/>
          <geom name="Spine" type="capsule" fromto="-0.0012065 0.0697365 0.0578231 -0.0012065 -0.0665349 0.0578231" size="0.08517"/>
          <body name="Neck" pos="-0.002413 0.00320153 0.115646">
            <joint name="Neck_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="Neck_z" type="hinge" axis="0 0 1" limited="false"/>
            <joint name="Neck_y" type="hinge" axis="0 1 0" limited="false"/>
            <geom name="Neck" type="capsule" fromto="0.00208639 -0.000657016 0.0211797 0.00762318 -0.00240058 0.0773858" size="0.04258"/>
            <body name="Neck1" pos="0.00970957 -0.0030576 0.0985655">
              <joint name="Neck1_x" type="hinge" axis="1 0 0" limited="false"/>
              <joint name="Neck1_z" type="hinge" axis="0 0 1" limited="false"/>
              <joint name="Neck1_y" type="hinge" axis="0 1 0" limited="false"/>
              <geom name="Neck1" type="capsule" fromto="-0.00149234 0.00125278 0.0212031 -0.00550508 0.00462139 0.0782159" size="0.04258"/>
              <body name="Head" pos="-0.00699742 0.00587417 0.099419">
                <joint name="Head_x" type="hinge" axis="1 0 0" limited="false"/>
                <joint name="Head_z" type="hinge" axis="0 0 1" limited="false"/>
                <joint name="Head_y" type="hinge" axis="0 1 0" limited="false"/>
                <geom name="Head" type="sphere" pos="-0.00176135 0.00104987 0.0499658" size="0.08517"/>
                <site name="head_camera_mount" pos="0.0766527 0 0.0550086" size="0.01" rgba="1 0 0 0.5"/>
                <camera name="egocentric" pos="0.0766527 0 0.0550086" xyaxes="0 -1 0 0.34202 0 0.939693" fovy="100"/>
                <site name="head_end" pos="-0.0035227 0.00209973 0.0999315" size="0.01" rgba="0 1 0 0.5"/>
              </body>
            </body>
          </body>
          <body name="LeftShoulder" pos="-0.002413 0.00320153 0.115646">
            <joint name="LeftShoulder_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="LeftShoulder_y" type="hinge" axis="0 1 0" limited="false"/>
            <joint name="LeftShoulder_z" type="hinge" axis="0 0 1" limited="false"/>
            <geom name="LeftShoulder" type="capsule" fromto="-0.00166402 0.0179785 0.00642106 -0.0159021 0.171811 0.0613625" size="0.03833"/>
            <body name="LeftArm" pos="-0.0175661 0.189789 0.0677836">
              <joint name="LeftArm_x" type="hinge" axis="1 0 0" limited="false"/>
              <joint name="LeftArm_y" type="hinge" axis="0 1 0" limited="false"/>
              <joint name="LeftArm_z" type="hinge" axis="0 0 1" limited="false"/>
              <geom name="LeftArm" type="capsule" fromto="0 0.0191632 0 0 0.2621 0" size="0.03833"/>
              <body name="LeftForeArm" pos="0 0.281263 0">
                <joint name="LeftForeArm" type="hinge" axis="0 0 -1" limited="true" range="-0.1745 2.8798"/>
                <geom name="LeftForeArm" type="capsule" fromto="0 0.0157564 0 0 0.180871 0" size="0.03151"/>
                <body name="LeftHand" pos="0 0.196628 0">
                  <joint name="LeftHand_x" type="hinge" axis="1 0 0" limited="false"/>
                  <joint name="LeftHand_y" type="hinge" axis="0 1 0" limited="false"/>
                  <joint name="LeftHand_z" type="hinge" axis="0 0 1" limited="false"/>
                  <geom name="LeftHand" type="capsule" fromto="0 0.0127754 0 0 0.0601463 0" size="0.02555"/>
                  <site name="hand_l_end" pos="0 0.0729217 0" size="0.01" rgba="0 1 0 0.5"/>
                </body>
              </body>
            </body>
          </body>
          <body name="RightShoulder" pos="-0.002413 0.00320153 0.115646">
            <joint name="RightShoulder_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="RightShoulder_y" type="hinge" axis="0 1 0" limited="false"/>
            <joint name="RightShoulder_z" type="hinge" axis="0 0 1" limited="false"/>
            <geom name="RightShoulder" type="capsule" fromto="-0.00224882 -0.0174315 0.00763622 -0.0205914 -0.159612 0.0699213" size="0.03833"/>
            <body name="RightArm" pos="-0.0228402 -0.177044 0.0775575">
              <joint name="RightArm_x" type="hinge" axis="1 0 0" limited="false"/>
              <joint name="RightArm_y" type="hinge" axis="0 1 0" limited="false"/>
              <joint name="RightArm_z" type="hinge" axis="0 0 1" limited="false"/>
              <geom name="RightArm" type="capsule" fromto="0 -0.0191632 0 0 -0.276713 0" size="0.03833"/>
              <body name="RightForeArm" pos="0 -0.295876 0">
                <joint name="RightForeArm" type="hinge" axis="-0 0 1" limited="true" range="-0.1745 2.8798"/>
                <geom name="RightForeArm" type="capsule" fromto="0 -0.0157564 0 0 -0.178648 0" size="0.03151"/>
                <body name="RightHand" pos="0 -0.194404 0">
                  <joint name="RightHand_x" type="hinge" axis="1 0 0" limited="false"/>
                  <joint name="RightHand_y" type="hinge" axis="0 1 0" limited="false"/>
                  <joint name="RightHand_z" type="hinge" axis="0 0 1" limited="false"/>
                  <geom name="RightHand" type="capsule" fromto="0 -0.0127754 0 0 -0.0506924 0" size="0.02555"/>
                  <site name="hand_r_end" pos="0 -0.0634678 0" size="0.01" rgba="0 1 0 0.5"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="LeftUpLeg_x" joint="LeftUpLeg_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="LeftUpLeg_z" joint="LeftUpLeg_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="LeftUpLeg_y" joint="LeftUpLeg_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="LeftLeg" joint="LeftLeg" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="LeftFoot_y" joint="LeftFoot_y" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="LeftFoot_x" joint="LeftFoot_x" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="LeftFoot_z" joint="LeftFoot_z" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="RightUpLeg_x" joint="RightUpLeg_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="RightUpLeg_z" joint="RightUpLeg_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="RightUpLeg_y" joint="RightUpLeg_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="RightLeg" joint="RightLeg" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="RightFoot_y" joint="RightFoot_y" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="RightFoot_x" joint="RightFoot_x" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="RightFoot_z" joint="RightFoot_z" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="LowerBack_x" joint="LowerBack_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="LowerBack_z" joint="LowerBack_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="LowerBack_y" joint="LowerBack_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="Spine_x" joint="Spine_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="Spine_z" joint="Spine_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="Spine_y" joint="Spine_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="Neck_x" joint="Neck_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="Neck_z" joint="Neck_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="Neck_y" joint="Neck_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="Neck1_x" joint="Neck1_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="Neck1_z" joint="Neck1_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="Neck1_y" joint="Neck1_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="Head_x" joint="Head_x" kp="60" kv="6" forcelimited="true" forcerange="-60 60" ctrllimited="false"/>
    <position name="Head_z" joint="Head_z" kp="60" kv="6" forcelimited="true" forcerange="-60 60" ctrllimited="false"/>
    <position name="Head_y" joint="Head_y" kp="60" kv="6" forcelimited="true" forcerange="-60 60" ctrllimited="false"/>
    <position name="LeftShoulder_x" joint="LeftShoulder_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="LeftShoulder_y" joint="LeftShoulder_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="LeftShoulder_z" joint="LeftShoulder_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="LeftArm_x" joint="LeftArm_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="LeftArm_y" joint="LeftArm_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="LeftArm_z" joint="LeftArm_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="LeftForeArm" joint="LeftForeArm" kp="100" kv="10" forcelimited="true" forcerange="-100 100" ctrllimited="false"/>
    <position name="LeftHand_x" joint="LeftHand_x" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="LeftHand_y" joint="LeftHand_y" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="LeftHand_z" joint="LeftHand_z" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="RightShoulder_x" joint="RightShoulder_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="RightShoulder_y" joint="RightShoulder_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="RightShoulder_z" joint="RightShoulder_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="RightArm_x" joint="RightArm_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="RightArm_y" joint="RightArm_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="RightArm_z" joint="RightArm_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="RightForeArm" joint="RightForeArm" kp="100" kv="10" forcelimited="true" forcerange="-100 100" ctrllimited="false"/>
    <position name="RightHand_x" joint="RightHand_x" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="RightHand_y" joint="RightHand_y" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="RightHand_z" joint="RightHand_z" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
  </actuator>
  <custom>
    <text name="egopose:height" data="1.4479"/>
    <text name="role:Hips" data="pelvis"/>
    <numeric name="end:Hips" data="0 0 0"/>
    <text name="role:LeftUpLeg" data="thigh_l"/>
    <numeric name="end:LeftUpLeg" data="0 0.138182 -0.379653"/>
    <text name="role:LeftLeg" data="shin_l"/>
    <numeric name="end:LeftLeg" data="0 0.144622 -0.397346"/>
    <text name="role:LeftFoot" data="foot_l"/>
    <numeric name="end:LeftFoot" data="0.198245 0.0088979 -0.0244467"/>
    <text name="role:RightUpLeg" data="thigh_r"/>
    <numeric name="end:RightUpLeg" data="0 -0.143512 -0.394295"/>
    <text name="role:RightLeg" data="shin_r"/>
    <numeric name="end:RightLeg" data="0 -0.144964 -0.398285"/>
    <text name="role:RightFoot" data="foot_r"/>
    <numeric name="end:RightFoot" data="0.201731 -0.00929809 -0.0255462"/>
    <text name="role:LowerBack" data="spine:0/3"/>
    <numeric name="end:LowerBack" data="-0.0109152 0.00159568 0.114898"/>
    <text name="role:Spine" data="spine:1/3"/>
    <numeric name="end:Spine" data="-0.002413 0.00320153 0.115646"/>
    <text name="role:Neck" data="neck:0/2"/>
    <numeric name="end:Neck" data="0.00970957 -0.0030576 0.0985655"/>
    <text name="role:Neck1" data="neck:1/2"/>
    <numeric name="end:Neck1" data="-0.00699742 0.00587417 0.099419"/>
    <text name="role:Head" data="head"/>
    <numeric name="end:Head" data="-0.0035227 0.00209973 0.0999315"/>
    <text name="role:LeftShoulder" data="clavicle_l"/>
    <numeric name="end:LeftShoulder" data="-0.0175661 0.189789 0.0677836"/>
    <text name="role:LeftArm" data="upperarm_l"/>
    <numeric name="end:LeftArm" data="0 0.281263 0"/>
    <text name="role:LeftForeArm" data="forearm_l"/>
    <numeric name="end:LeftForeArm" data="0 0.196628 0"/>
    <text name="role:LeftHand" data="hand_l"/>
    <numeric name="end:LeftHand" data="0 0.0729217 0"/>
    <text name="role:RightShoulder" data="clavicle_r"/>
    <numeric name="end:RightShoulder" data="-0.0228402 -0.177044 0.0775575"/>
    <text name="role:RightArm" data="upperarm_r"/>
    <numeric name="end:RightArm" data="0 -0.295876 0"/>
    <text name="role:RightForeArm" data="forearm_r"/>
    <numeric name="end:RightForeArm" data="0 -0.194404 0"/>
    <text name="role:RightHand" data="hand_r"/>
    <numeric name="end:RightHand" data="0 -0.0634678 0"/>
  </custom>
</mujoco>
