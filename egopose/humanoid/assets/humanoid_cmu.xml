<mujoco model="egopose_humanoid_cmu">
  <!-- source skeleton: envpool-assets 0.4.1 locomotion/walkers/assets/humanoid_CMU_V2020.xml (CMU 31-bone ASF rig) -->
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
    <geom name="floor" type="plane" size="50 50 1" material="grid" contype="0" conaffinity="1"/>
    <body name="root" pos="0 0 0.926103">
      <freejoint name="root"/>
      <geom name="root" type="capsule" fromto="0.0494461 0.101937 -0.0918074 0.0494461 -0.101937 -0.0918074" size="0.08722"/>
      <body name="lfemur" pos="0.0494461 0.101937 -0.0918074">
        <joint name="lfemur_x" type="hinge" axis="1 0 0" limited="false"/>
        <joint name="lfemur_z" type="hinge" axis="0 0 1" limited="false"/>
        <joint name="lfemur_y" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="lfemur" type="capsule" fromto="0 0.0117749 -0.0323513 0 0.126724 -0.348173" size="0.06886"/>
        <body name="ltibia" pos="0 0.138499 -0.380524">
          <joint name="ltibia" type="hinge" axis="-0 0.939693 0.34202" limited="true" range="-0.1745 2.8798"/>
          <geom name="ltibia" type="capsule" fromto="0 0.00816394 -0.0224303 0 0.134011 -0.368193" size="0.04774"/>
          <body name="lfoot" pos="0 0.142175 -0.390624">
            <joint name="lfoot_y" type="hinge" axis="0 1 0" limited="false"/>
            <joint name="lfoot_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="lfoot_z" type="hinge" axis="0 0 1" limited="false"/>
            <geom name="lfoot" type="box" pos="0.0652343 0.00731505 -0.0223931" size="0.111138 0.0413131 0.0407545"/>
            <site name="foot_l_end" pos="0.176372 0.0146301 -0.0401959" size="0.01" rgba="0 1 0 0.5"/>
          </body>
        </body>
      </body>
      <body name="rfemur" pos="0.0494461 -0.101937 -0.0918074">
        <joint name="rfemur_x" type="hinge" axis="1 0 0" limited="false"/>
        <joint name="rfemur_z" type="hinge" axis="0 0 1" limited="false"/>
        <joint name="rfemur_y" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="rfemur" type="capsule" fromto="0 -0.0117749 -0.0323513 0 -0.126724 -0.348173" size="0.06886"/>
        <body name="rtibia" pos="0 -0.138499 -0.380524">
          <joint name="rtibia" type="hinge" axis="0 0.939693 -0.34202" limited="true" range="-0.1745 2.8798"/>
          <geom name="rtibia" type="capsule" fromto="0 -0.00816394 -0.0224303 0 -0.134011 -0.368193" size="0.04774"/>
          <body name="rfoot" pos="0 -0.142175 -0.390624">
            <joint name="rfoot_y" type="hinge" axis="0 1 0" limited="false"/>
            <joint name="rfoot_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="rfoot_z" type="hinge" axis="0 0 1" limited="false"/>
            <geom name="rfoot" type="box" pos="0.0652343 -0.00731505 -0.0223931" size="0.111138 0.0413131 0.0407545"/>
            <site name="foot_r_end" pos="0.176372 -0.0146301 -0.0401959" size="0.01" rgba="0 1 0 0.5"/>
          </body>
        </body>
      </body>
      <body name="lowerback" pos="0 0 0">
        <joint name="lowerback_x" type="hinge" axis="1 0 0" limited="false"/>
        <joint name="lowerback_z" type="hinge" axis="0 0 1" limited="false"/>
        <joint name="lowerback_y" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="lowerback" type="capsule" fromto="-0.00402649 0.0553671 0.0566065 -0.00402649 -0.0548012 0.0566065" size="0.09181"/>
        <body name="upperback" pos="-0.00805298 0.000565862 0.113213">
          <joint name="upperback_x" type="hinge" axis="1 0 0" limited="false"/>
          <joint name="upperback_z" type="hinge" axis="0 0 1" limited="false"/>
          <joint name="upperback_y" type="hinge" axis="0 1 0" limited="false"/>
          <geom name="upperback" type="capsule" fromto="0.000468411 0.0737018 0.05678 0.000468411 -0.0731892 0.05678" size="0.09181"/>
          <body name="thorax" pos="0.000936821 0.000512528 0.11356">
            <joint name="thorax_x" type="hinge" axis="1 0 0" limited="false"/>
            <joint name="thorax_z" type="hinge" axis="0 0 1" limited="false"/>
            <joint name="thorax_y" type="hinge" axis="0 1 0" limited="false"/>
            <geom name="thorax" type="capsule" fromto="0.00234018 0.0734455 0.0569725 0.00234018 -0.0734455 0.0569725" size="0.09181"/>
            <body name="lowerneck" pos="0.00468037 0 0.113945">
              <joint name="lowerneck_x" type="hinge" axis="1 0 0" limited="false"/>
              <joint name="lowerneck_z" type="hinge" axis="0 0 1" limited="false"/>
              <joint name="lowerneck_y" type="hinge" axis="0 1 0" limited="false"/>
              <geom name="lowerneck" type="capsule" fromto="0.0026718 -0.000825358 0.02262 0.0080154 -0.00247607 0.0678601" size="0.0459"/>
              <body name="upperneck" pos="0.0106872 -0.00330143 0.0904801">
                <joint name="upperneck_x" type="hinge" axis="1 0 0" limited="false"/>
                <joint name="upperneck_z" type="hinge" axis="0 0 1" limited="false"/>
                <joint name="upperneck_y" type="hinge" axis="0 1 0" limited="false"/>
                <geom name="upperneck" type="capsule" fromto="-0.000792729 0.00017675 0.0229373 -0.00370015 0.000825 0.107063" size="0.0459"/>
                <body name="head" pos="-0.00449288 0.00100175 0.13">
                  <joint name="head_x" type="hinge" axis="1 0 0" limited="false"/>
                  <joint name="head_z" type="hinge" axis="0 0 1" limited="false"/>
                  <joint name="head_y" type="hinge" axis="0 1 0" limited="false"/>
                  <geom name="head" type="sphere" pos="0.025 0.000341465 0.048184" size="0.09181"/>
                  <site name="head_camera_mount" pos="0.0826262 0 0.059713" size="0.01" rgba="1 0 0 0.5"/>
                  <camera name="egocentric" pos="0.0826262 0 0.059713" xyaxes="0 -1 0 0 0 1" fovy="100"/>
                  <site name="head_end" pos="0.05 0.00068293 0.096368" size="0.01" rgba="0 1 0 0.5"/>
                </body>
              </body>
            </body>
            <body name="lclavicle" pos="0.00468037 0 0.113945">
              <joint name="lclavicle_x" type="hinge" axis="1 0 0" limited="false"/>
              <joint name="lclavicle_y" type="hinge" axis="0 1 0" limited="false"/>
              <joint name="lclavicle_z" type="hinge" axis="0 0 1" limited="false"/>
              <geom name="lclavicle" type="capsule" fromto="0.00109817 0.0184497 0.00922483 0.00961593 0.16155 0.0807752" size="0.04131"/>
              <body name="lhumerus" pos="0.0107141 0.18 0.09">
                <joint name="lhumerus_x" type="hinge" axis="1 0 0" limited="false"/>
                <joint name="lhumerus_y" type="hinge" axis="0 1 0" limited="false"/>
                <joint name="lhumerus_z" type="hinge" axis="0 0 1" limited="false"/>
                <geom name="lhumerus" type="capsule" fromto="0 0.0206565 0 0 0.256186 0" size="0.04131"/>
                <body name="lradius" pos="0 0.276843 0">
                  <joint name="lradius" type="hinge" axis="0 0 -1" limited="true" range="-0.1745 2.8798"/>
                  <geom name="lradius" type="capsule" fromto="0 0.0169843 0 0 0.164552 0" size="0.03397"/>
                  <body name="lwrist" pos="0 0.181536 0">
                    <joint name="lwrist_x" type="hinge" axis="1 0 0" limited="false"/>
                    <joint name="lwrist_y" type="hinge" axis="0 1 0" limited="false"/>
                    <joint name="lwrist_z" type="hinge" axis="0 0 1" limited="false"/>
                    <geom name="lwrist" type="capsule" fromto="0.00299042 0.0134424 2.99042e-09 0.0450096 0.202325 4.50096e-08" size="0.02754"/>
                    <site name="hand_l_end" pos="0.048 0.215768 4.8e-08" size="0.01" rgba="0 1 0 0.5"/>
                  </body>
                </body>
              </body>
            </body>
            <body name="rclavicle" pos="0.00468037 0 0.113945">
              <joint name="rclavicle_x" type="hinge" axis="1 0 0" limited="false"/>
              <joint name="rclavicle_y" type="hinge" axis="0 1 0" limited="false"/>
              <joint name="rclavicle_z" type="hinge" axis="0 0 1" limited="false"/>
              <geom name="rclavicle" type="capsule" fromto="0.00109817 -0.0184497 0.00922483 0.00961593 -0.16155 0.0807752" size="0.04131"/>
              <body name="rhumerus" pos="0.0107141 -0.18 0.09">
                <joint name="rhumerus_x" type="hinge" axis="1 0 0" limited="false"/>
                <joint name="rhumerus_y" type="hinge" axis="0 1 0" limited="false"/>
                <joint name="rhumerus_z" type="hinge" axis="0 0 1" limited="false"/>
                <geom name="rhumerus" type="capsule" fromto="0 -0.0206565 0 0 -0.256186 0" size="0.04131"/>
                <body name="rradius" pos="0 -0.276843 0">
                  <joint name="rradius" type="hinge" axis="-0 0 1" limited="true" range="-0.1745 2.8798"/>
                  <geom name="rradius" type="capsule" fromto="0 -0.0169843 0 0 -0.164552 0" size="0.03397"/>
                  <body name="rwrist" pos="0 -0.181536 0">
                    <joint name="rwrist_x" type="hinge" axis="1 0 0" limited="false"/>
                    <joint name="rwrist_y" type="hinge" axis="0 1 0" limited="false"/>
                    <joint name="rwrist_z" type="hinge" axis="0 0 1" limited="false"/>
                    <geom name="rwrist" type="capsule" fromto="0.00299042 -0.0134424 2.99042e-09 0.0450096 -0.202325 4.50096e-08" size="0.02754"/>
                    <site name="hand_r_end" pos="0.048 -0.215768 4.8e-08" size="0.01" rgba="0 1 0 0.5"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="lfemur_x" joint="lfemur_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="lfemur_z" joint="lfemur_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="lfemur_y" joint="lfemur_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="ltibia" joint="ltibia" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="lfoot_y" joint="lfoot_y" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="lfoot_x" joint="lfoot_x" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="lfoot_z" joint="lfoot_z" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="rfemur_x" joint="rfemur_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="rfemur_z" joint="rfemur_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="rfemur_y" joint="rfemur_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="rtibia" joint="rtibia" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="rfoot_y" joint="rfoot_y" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="rfoot_x" joint="rfoot_x" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="rfoot_z" joint="rfoot_z" kp="400" kv="40" forcelimited="true" forcerange="-400 400" ctrllimited="false"/>
    <position name="lowerback_x" joint="lowerback_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="lowerback_z" joint="lowerback_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="lowerback_y" joint="lowerback_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="upperback_x" joint="upperback_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="upperback_z" joint="upperback_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="upperback_y" joint="upperback_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="thorax_x" joint="thorax_x" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="thorax_z" joint="thorax_z" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="thorax_y" joint="thorax_y" kp="500" kv="50" forcelimited="true" forcerange="-500 500" ctrllimited="false"/>
    <position name="lowerneck_x" joint="lowerneck_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lowerneck_z" joint="lowerneck_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lowerneck_y" joint="lowerneck_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="upperneck_x" joint="upperneck_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="upperneck_z" joint="upperneck_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="upperneck_y" joint="upperneck_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="head_x" joint="head_x" kp="60" kv="6" forcelimited="true" forcerange="-60 60" ctrllimited="false"/>
    <position name="head_z" joint="head_z" kp="60" kv="6" forcelimited="true" forcerange="-60 60" ctrllimited="false"/>
    <position name="head_y" joint="head_y" kp="60" kv="6" forcelimited="true" forcerange="-60 60" ctrllimited="false"/>
    <position name="lclavicle_x" joint="lclavicle_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lclavicle_y" joint="lclavicle_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lclavicle_z" joint="lclavicle_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lhumerus_x" joint="lhumerus_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lhumerus_y" joint="lhumerus_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lhumerus_z" joint="lhumerus_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="lradius" joint="lradius" kp="100" kv="10" forcelimited="true" forcerange="-100 100" ctrllimited="false"/>
    <position name="lwrist_x" joint="lwrist_x" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="lwrist_y" joint="lwrist_y" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="lwrist_z" joint="lwrist_z" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="rclavicle_x" joint="rclavicle_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="rclavicle_y" joint="rclavicle_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="rclavicle_z" joint="rclavicle_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="rhumerus_x" joint="rhumerus_x" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="rhumerus_y" joint="rhumerus_y" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="rhumerus_z" joint="rhumerus_z" kp="150" kv="15" forcelimited="true" forcerange="-150 150" ctrllimited="false"/>
    <position name="rradius" joint="rradius" kp="100" kv="10" forcelimited="true" forcerange="-100 100" ctrllimited="false"/>
    <position name="rwrist_x" joint="rwrist_x" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="rwrist_y" joint="rwrist_y" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
    <position name="rwrist_z" joint="rwrist_z" kp="50" kv="5" forcelimited="true" forcerange="-50 50" ctrllimited="false"/>
  </actuator>
  <custom>
    <text name="egopose:height" data="1.5607"/>
    <text name="role:root" data="pelvis"/>
    <numeric name="end:root" data="0 0 0"/>
    <text name="role:lfemur" data="thigh_l"/>
    <numeric name="end:lfemur" data="0 0.138499 -0.380524"/>
    <text name="role:ltibia" data="shin_l"/>
    <numeric name="end:ltibia" data="0 0.142175 -0.390624"/>
    <text name="role:lfoot" data="foot_l"/>
    <numeric name="end:lfoot" data="0.176372 0.0146301 -0.0401959"/>
    <text name="role:rfemur" data="thigh_r"/>
    <numeric name="end:rfemur" data="0 -0.138499 -0.380524"/>
    <text name="role:rtibia" data="shin_r"/>
    <numeric name="end:rtibia" data="0 -0.142175 -0.390624"/>
    <text name="role:rfoot" data="foot_r"/>
    <numeric name="end:rfoot" data="0.176372 -0.0146301 -0.0401959"/>
    <text name="role:lowerback" data="spine:0/3"/>
    <numeric name="end:lowerback" data="-0.00805298 0.000565862 0.113213"/>
    <text name="role:upperback" data="spine:1/3"/>
    <numeric name="end:upperback" data="0.000936821 0.000512528 0.11356"/>
    <text name="role:thorax" data="spine:2/3"/>
    <numeric name="end:thorax" data="0.00468037 0 0.113945"/>
    <text name="role:lowerneck" data="neck:0/2"/>
    <numeric name="end:lowerneck" data="0.0106872 -0.00330143 0.0904801"/>
    <text name="role:upperneck" data="neck:1/2"/>
    <numeric name="end:upperneck" data="-0.00449288 0.00100175 0.13"/>
    <text name="role:head" data="head"/>
    <numeric name="end:head" data="0.05 0.00068293 0.096368"/>
    <text name="role:lclavicle" data="clavicle_l"/>
    <numeric name="end:lclavicle" data="0.0107141 0.18 0.09"/>
    <text name="role:lhumerus" data="upperarm_l"/>
    <numeric name="end:lhumerus" data="0 0.276843 0"/>
    <text name="role:lradius" data="forearm_l"/>
    <numeric name="end:lradius" data="0 0.181536 0"/>
    <text name="role:lwrist" data="hand_l"/>
    <numeric name="end:lwrist" data="0.048 0.215768 4.8e-08"/>
    <text name="role:rclavicle" data="clavicle_r"/>
    <numeric name="end:rclavicle" data="0.0107141 -0.18 0.09"/>
    <text name="role:rhumerus" data="upperarm_r"/>
    <numeric name="end:rhumerus" data="0 -0.276843 0"/>
    <text name="role:rradius" data="forearm_r"/>
    <numeric name="end:rradius" data="0 -0.181536 0"/>
    <text name="role:rwrist" data="hand_r"/>
    <numeric name="end:rwrist" data="0.048 -0.215768 4.8e-08"/>
  </custom>
</mujoco>
