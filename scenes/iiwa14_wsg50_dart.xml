<!--
  mjxdart throw scene: KUKA LBR iiwa 14 R820 + Schunk WSG 50 + steel-tip dart + regulation dartboard.

  Written for mjxdart from published numbers (see the mjxdart README, "Scene"); no model file was
  copied. SI units, radians.

  World convention (used by every mjxdart module):
    origin at the arm's base plane (link 0), +x toward the board (the throw direction),
    +z up, +y to the robot's left. The default board (the seed paper's setup) has its face centre at
    (2.0, -0.3, 1.5) and faces the robot (face normal -x).

  Arm: joint origins/axes from the Drake iiwa14 URDF table (Menagerie-identical), URDF link masses,
    COMs and diagonal inertias, armature = rotor inertia x gear ratio^2, joint damping 0.5.
    Actuators are PD servos with one command each: force = kp (u - q) - kv qdot, clamped to the
    datasheet torque. mjxdart writes u = q_des + (kv qdot_des + tau_ff) / kp, so the same servo
    carries the feed-forward torque and the whole throw is defined by the command series u(t).
  Gripper: Drake's WSG mount, X_7G = (rpy 90 0 90 deg, 0.114 m along link 7 z): gripper body x is
    the finger travel (link 7 y), body y the approach direction (link 7 z). Each finger is a slide
    joint with a force-limited position servo; mjxdart's command profiles cap the finger speed and
    acceleration at the WSG's 0.42 m/s and 5 m/s^2 (relative to each other).
  Dart: 22 g, body frame at the COM with +z toward the tip, COM 54 mm behind the tip, transverse
    inertia 1.1e-5 kg m^2. Collision geometry: one capsule on the barrel (MJX has no cylinder-box or
    cylinder-sphere-free fast path; capsule-sphere is analytic). Flights are visual only.
  Contacts: only the four finger pads against the barrel, as explicit pairs; everything else has
    contype = conaffinity = 0. The planning variant (mjxdart.scene.load_planning_model) switches the
    arm/gripper collision capsules in group 3 on for self-collision checks.
  Board: a mocap body, so its pose is per-rollout data (mjx.Data.mocap_pos/quat), no recompilation.
    Board frame: origin at the bull on the face plane, +z out of the face toward the thrower,
    +y up (toward the 20), +x to the thrower's right. Visual only: hits are found geometrically.
-->
<mujoco model="iiwa14_wsg50_dart">
  <compiler angle="radian" autolimits="true"/>
  <!-- ls_iterations 3 (MuJoCo's default 50, MJX's docs suggest fewer): MJX's constraint step +14 % on
       an H100, whole throws ~+9 % on a CPU; the default plan's hit moved 0.002 mm in MJX and not at all
       in C MuJoCo, whose line search here ends within one iteration (benchmarks/README.md).
       tolerance 1e-4 (MuJoCo's default 1e-8 is below float32's resolution: MJX's Newton loop ran a lane
       until an iteration changed nothing, and a vmapped loop runs to the batch's slowest lane): whole
       throws +16 % on an H100 (2026-12-21); the default
       plan's C MuJoCo float64 hit moved 0.07 mm, 64 perturbed MJX throws a median 0.004 mm (max
       0.95 mm), no flag changed; 1e-3 moved C 5.2 mm and 8 of 64 MJX lanes > 1 mm (benchmarks/README.md).
       integrator Euler with eulerdamp off (fully explicit; implicitfast until 2026-12-25): the servo
       commands then carry no dt-dependent implicit-damping term, so a series means the same servo at
       every physics step, and a step needs no M - dt D factorization. The 24-board sweep searched at
       1/8 ms converged on 24 of 24 boards either way, with a median converged miss of 0.33 mm against
       0.79 (p90 1.05 against 1.14, worst 2.32 against 4.95); whole throws at 1/4 ms +5 % on one H100
       (docs/converged-physics.md, "The scene's integrator"). Stable here: dt kv / (m + armature) is
       0.25 for the fingers at 1/4 ms (explicit damping needs < 2). -->
  <option timestep="0.001" integrator="Euler" cone="pyramidal" iterations="10" ls_iterations="3" tolerance="1e-4" impratio="10"
          gravity="0 0 -9.81">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0"/>
    <joint damping="0.5"/>
    <default class="arm_visual">
      <geom type="capsule" group="1" rgba="0.95 0.55 0.1 1" density="0"/>
    </default>
    <default class="arm_collision">
      <geom type="capsule" group="3" rgba="0.2 0.6 0.9 0.3" density="0"/>
    </default>
    <default class="pad">
      <geom type="sphere" size="0.004" group="2" rgba="0.1 0.1 0.1 1" density="0"/>
    </default>
  </default>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.82 0.82 0.8" rgb2="0.72 0.72 0.7"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light name="key" pos="1 -1 3" dir="-0.3 0.3 -1" directional="true"/>
    <geom name="floor" type="plane" size="4 4 0.05" material="floor" group="0"/>
    <camera name="side" pos="1.0 -3.2 1.3" xyaxes="1 0 0 0 0.2 1" mode="fixed"/>
    <camera name="behind" pos="-1.2 -0.15 1.6" xyaxes="0 -1 0 0.2 0 1" mode="fixed"/>

    <!-- ============================ KUKA iiwa 14 R820 ============================ -->
    <body name="iiwa_link_0">
      <inertial pos="-0.1 0 0.07" mass="5.0" diaginertia="0.05 0.06 0.03"/>
      <geom class="arm_visual" type="cylinder" size="0.12 0.0787" pos="0 0 0.0787"/>
      <geom class="arm_collision" name="col_link0" type="cylinder" size="0.139 0.085" pos="-0.015 0 0.07"/>
      <body name="iiwa_link_1" pos="0 0 0.1575">
        <joint name="iiwa_joint_1" axis="0 0 1" range="-2.96706 2.96706" armature="3.38"/>
        <inertial pos="0 -0.03 0.12" mass="5.76" diaginertia="0.033 0.0333 0.0123"/>
        <geom class="arm_visual" size="0.09" fromto="0 0 0.02 0 0 0.2"/>
        <geom class="arm_collision" name="col_link1" size="0.1" fromto="0 -0.014 0.03 0 -0.014 0.16"/>
        <body name="iiwa_link_2" pos="0 0 0.2025" quat="0 0 0.7071067811865476 0.7071067811865476">
          <joint name="iiwa_joint_2" axis="0 0 1" range="-2.0944 2.0944" armature="3.38"/>
          <inertial pos="0.0003 0.059 0.042" mass="6.35" diaginertia="0.0305 0.011 0.0304"/>
          <geom class="arm_visual" size="0.09" fromto="0 0 0 0 0.19 0"/>
          <geom class="arm_collision" name="col_link2" size="0.1" fromto="0 0.0 0.035 0 0.13 0.035"/>
          <body name="iiwa_link_3" pos="0 0.2045 0" quat="0 0 0.7071067811865476 0.7071067811865476">
            <joint name="iiwa_joint_3" axis="0 0 1" range="-2.96706 2.96706" armature="3.38"/>
            <inertial pos="0 0.03 0.13" mass="3.5" diaginertia="0.025 0.0238 0.0076"/>
            <geom class="arm_visual" size="0.08" fromto="0 0 0.02 0 0 0.2"/>
            <geom class="arm_collision" name="col_link3" size="0.09" fromto="0 0.025 0.06 0 0.025 0.17"/>
            <body name="iiwa_link_4" pos="0 0 0.2155" quat="0.7071067811865476 0.7071067811865476 0 0">
              <joint name="iiwa_joint_4" axis="0 0 1" range="-2.0944 2.0944" armature="3.38"/>
              <inertial pos="0 0.067 0.034" mass="3.5" diaginertia="0.017 0.006 0.0164"/>
              <geom class="arm_visual" size="0.08" fromto="0 0 0 0 0.17 0"/>
              <geom class="arm_collision" name="col_link4" size="0.09" fromto="0 0.0 0.025 0 0.11 0.025"/>
              <body name="iiwa_link_5" pos="0 0.1845 0" quat="0 0 0.7071067811865476 0.7071067811865476">
                <joint name="iiwa_joint_5" axis="0 0 1" range="-2.96706 2.96706" armature="1.32"/>
                <inertial pos="0.0001 0.021 0.076" mass="3.5" diaginertia="0.01 0.0087 0.00449"/>
                <geom class="arm_visual" size="0.07" fromto="0 0 0.02 0 0 0.2"/>
                <geom class="arm_collision" name="col_link5" size="0.07" fromto="0 0.03 0.06 0 0.03 0.18"/>
                <body name="iiwa_link_6" pos="0 0 0.2155" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <joint name="iiwa_joint_6" axis="0 0 1" range="-2.0944 2.0944" armature="1.16"/>
                  <inertial pos="0 0.0006 0.0004" mass="1.8" diaginertia="0.0049 0.0047 0.0036"/>
                  <geom class="arm_visual" size="0.07" fromto="0 -0.04 0 0 0.06 0"/>
                  <geom class="arm_collision" name="col_link6" size="0.075" fromto="0 -0.02 0 0 0.04 0"/>
                  <body name="iiwa_link_7" pos="0 0.081 0" quat="0 0 0.7071067811865476 0.7071067811865476">
                    <joint name="iiwa_joint_7" axis="0 0 1" range="-3.05433 3.05433" armature="1.16"/>
                    <inertial pos="0 0 0.02" mass="1.2" diaginertia="0.001 0.001 0.001"/>
                    <geom class="arm_visual" type="cylinder" size="0.05 0.0225" pos="0 0 0.0225"/>
                    <geom class="arm_collision" name="col_link7" type="cylinder" size="0.052 0.0225" pos="0 0 0.0225"/>
                    <site name="flange" pos="0 0 0.045" size="0.005" rgba="1 0 0 1"/>

                    <!-- ======================= Schunk WSG 50 ======================= -->
                    <!-- xyaxes: body x = link 7 +y (finger travel), body y = link 7 +z (approach). -->
                    <body name="wsg_body" pos="0 0 0.114" xyaxes="0 1 0 0 0 1">
                      <inertial pos="0 0 0" mass="0.988882" diaginertia="6.39e-4 1.963e-3 2.19e-3"/>
                      <geom name="wsg_palm" type="box" size="0.073 0.03625 0.025" group="1" rgba="0.3 0.3 0.32 1"/>
                      <geom class="arm_collision" name="col_wsg" type="box" size="0.073 0.03625 0.025"/>
                      <site name="tool" pos="0 0.096 0" size="0.003" rgba="0 1 0 1"/>
                      <body name="wsg_left_finger" pos="-0.004 0 0">
                        <joint name="wsg_left_finger_joint" type="slide" axis="1 0 0" range="-0.055 0"
                               damping="2" armature="0.05"/>
                        <inertial pos="-0.006 0.077 0" mass="0.05" diaginertia="2.97e-5 2.27e-6 2.86e-5"/>
                        <geom name="wsg_left_finger_box" type="box" size="0.006 0.041 0.01" pos="-0.01 0.077 0"
                              group="1" rgba="0.5 0.5 0.55 1"/>
                        <geom class="pad" name="left_pad_rear" pos="0 0.086 0"/>
                        <geom class="pad" name="left_pad_front" pos="0 0.106 0"/>
                      </body>
                      <body name="wsg_right_finger" pos="0.004 0 0">
                        <joint name="wsg_right_finger_joint" type="slide" axis="1 0 0" range="0 0.055"
                               damping="2" armature="0.05"/>
                        <inertial pos="0.006 0.077 0" mass="0.05" diaginertia="2.97e-5 2.27e-6 2.86e-5"/>
                        <geom name="wsg_right_finger_box" type="box" size="0.006 0.041 0.01" pos="0.01 0.077 0"
                              group="1" rgba="0.5 0.5 0.55 1"/>
                        <geom class="pad" name="right_pad_rear" pos="0 0.086 0"/>
                        <geom class="pad" name="right_pad_front" pos="0 0.106 0"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- ============================ Steel-tip dart ============================ -->
    <!-- Placed by mjxdart.scene.grasp_state(): the tool site sits 60 mm behind the tip. -->
    <body name="dart" pos="0 0 1.5">
      <freejoint name="dart_free"/>
      <inertial pos="0 0 0" mass="0.022" diaginertia="1.1e-5 1.1e-5 2.0e-7"/>
      <geom name="dart_barrel" type="capsule" size="0.0035" fromto="0 0 -0.0195 0 0 0.0185"
            group="1" rgba="0.7 0.7 0.75 1"/>
      <geom name="dart_point" type="cylinder" size="0.0012 0.016" pos="0 0 0.038" group="1"
            rgba="0.85 0.85 0.85 1"/>
      <geom name="dart_shaft" type="cylinder" size="0.0025 0.014" pos="0 0 -0.037" group="1"
            rgba="0.1 0.1 0.1 1"/>
      <geom name="dart_flight_a" type="box" size="0.018 0.0003 0.02" pos="0 0 -0.071" group="1"
            rgba="0.1 0.3 0.9 1"/>
      <geom name="dart_flight_b" type="box" size="0.0003 0.018 0.02" pos="0 0 -0.071" group="1"
            rgba="0.1 0.3 0.9 1"/>
      <site name="dart_tip" pos="0 0 0.054" size="0.002" rgba="1 0 0 1"/>
      <site name="dart_tail" pos="0 0 -0.091" size="0.002" rgba="0 0 1 1"/>
    </body>

    <!-- ============================ Dartboard ============================ -->
    <!-- Face centre (2.0, -0.3, 1.5); quat rotates board z to world -x, board y to world +z. -->
    <body name="board" mocap="true" pos="2.0 -0.3 1.5" quat="0.5 0.5 -0.5 -0.5">
      <geom name="board_face" type="cylinder" size="0.2255 0.01905" pos="0 0 -0.01905" group="1"
            rgba="0.12 0.12 0.12 1"/>
      <geom name="board_double" type="cylinder" size="0.170 0.0005" pos="0 0 0.0005" group="1"
            rgba="0.75 0.1 0.1 1"/>
      <geom name="board_single_outer" type="cylinder" size="0.162 0.0006" pos="0 0 0.0006" group="1"
            rgba="0.93 0.88 0.75 1"/>
      <geom name="board_treble" type="cylinder" size="0.107 0.0007" pos="0 0 0.0007" group="1"
            rgba="0.1 0.55 0.2 1"/>
      <geom name="board_single_inner" type="cylinder" size="0.099 0.0008" pos="0 0 0.0008" group="1"
            rgba="0.93 0.88 0.75 1"/>
      <geom name="board_bull" type="cylinder" size="0.0159 0.0009" pos="0 0 0.0009" group="1"
            rgba="0.1 0.55 0.2 1"/>
      <geom name="board_inner_bull" type="cylinder" size="0.00635 0.001" pos="0 0 0.001" group="1"
            rgba="0.75 0.1 0.1 1"/>
      <site name="board_centre" pos="0 0 0" size="0.003" rgba="1 1 0 1"/>
    </body>
  </worldbody>

  <contact>
    <pair name="pair_left_rear" geom1="left_pad_rear" geom2="dart_barrel" condim="3" friction="1.0 1.0"
          solref="0.002 1" solimp="0.95 0.99 0.001"/>
    <pair name="pair_left_front" geom1="left_pad_front" geom2="dart_barrel" condim="3" friction="1.0 1.0"
          solref="0.002 1" solimp="0.95 0.99 0.001"/>
    <pair name="pair_right_rear" geom1="right_pad_rear" geom2="dart_barrel" condim="3" friction="1.0 1.0"
          solref="0.002 1" solimp="0.95 0.99 0.001"/>
    <pair name="pair_right_front" geom1="right_pad_front" geom2="dart_barrel" condim="3" friction="1.0 1.0"
          solref="0.002 1" solimp="0.95 0.99 0.001"/>
  </contact>

  <actuator>
    <!-- Arm: kp 2000 N m/rad, kv 200 N m s/rad (Menagerie gains), datasheet torque limits. -->
    <general name="act_joint_1" joint="iiwa_joint_1" gainprm="2000" biastype="affine" biasprm="0 -2000 -200" forcerange="-320 320"/>
    <general name="act_joint_2" joint="iiwa_joint_2" gainprm="2000" biastype="affine" biasprm="0 -2000 -200" forcerange="-320 320"/>
    <general name="act_joint_3" joint="iiwa_joint_3" gainprm="2000" biastype="affine" biasprm="0 -2000 -200" forcerange="-176 176"/>
    <general name="act_joint_4" joint="iiwa_joint_4" gainprm="2000" biastype="affine" biasprm="0 -2000 -200" forcerange="-176 176"/>
    <general name="act_joint_5" joint="iiwa_joint_5" gainprm="2000" biastype="affine" biasprm="0 -2000 -200" forcerange="-110 110"/>
    <general name="act_joint_6" joint="iiwa_joint_6" gainprm="2000" biastype="affine" biasprm="0 -2000 -200" forcerange="-40 40"/>
    <general name="act_joint_7" joint="iiwa_joint_7" gainprm="2000" biastype="affine" biasprm="0 -2000 -200" forcerange="-40 40"/>
    <!-- Fingers: stiff position servos, 80 N per finger (Drake's effort limit). -->
    <general name="act_left_finger" joint="wsg_left_finger_joint" gainprm="20000" biastype="affine"
             biasprm="0 -20000 -100" forcerange="-80 80"/>
    <general name="act_right_finger" joint="wsg_right_finger_joint" gainprm="20000" biastype="affine"
             biasprm="0 -20000 -100" forcerange="-80 80"/>
  </actuator>
</mujoco>
