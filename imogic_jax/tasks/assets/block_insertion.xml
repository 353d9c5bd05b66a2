<!--
  2-D block insertion of Khader et al. (section V-A), geometry from the authors' environment
  files (docs/tasks.md). A top-down view of the x-y plane: no gravity and no floor, so
  the only forces on the block are the policy's, its joint damping and the walls' contacts.

  The block body sits at the world origin with one slide joint per axis: qpos = (x, y) of the
  block centre in metres, qvel its velocity. Its half-size in y (0.049 here, Tasks 2-3: 2 mm
  total clearance in the 0.10 m wide slot) is replaced by BlockInsertion through mujoco.MjSpec
  (0.04975 for Task 1: 0.5 mm clearance).

  Walls (centre; half-size in x, y): upper (0.40, 0.05; 0.05, 0.10), lower (0.40, -0.25; 0.05,
  0.10), back (0.50, -0.10; 0.05, 0.25). The slot opens towards -x between y = -0.15 and -0.05
  and is 0.10 m deep; the fully inserted block (centre at the goal (0.40, -0.10)) touches the
  back wall. The walls are 0.12 m tall, taller than the 0.10 m block, so that a block face
  meets a wall face well inside it and the box-box collision gives four clean face contacts.
-->
<mujoco model="block_insertion">
  <compiler angle="radian"/>

  <!--
    Physics for a 0.5 mm clearance, chosen by measurement (tests/tasks/test_block.py checks the
    contact; the figures below come from one-off sweeps):
    - timestep 2 ms (5 physics steps per 10 ms control step): the coarsest step in MuJoCo's
      0.5-2 ms range for contact-rich work, since MJX on CPU pays for every step. Success of
      fixed policies does not change when it is halved (see contact time constant below).
    - implicitfast integrates the joint damping implicitly. Newton converges in at most four
      iterations on this 2-DOF problem; a line search takes 2 evaluations as a rule and up to
      23 under a sustained push (2 in 10^4 never meet the tolerance; raising the cap from 50
      to 200 changed no outcome). Caps of 20 and 50 bound MJX's batched loops without cutting
      solves short. With 10 line-search steps a block pressed into the slot side chattered and
      slid out, and (at 4 ms contact) 42 of 100 policies changed outcome when the timestep
      was halved.
    - elliptic friction cones: the exact Coulomb cone rather than its pyramid approximation.
    These are the native engine's settings. MJX runs the block with 4 Newton and 8 line-search
    iterations and pyramidal cones (BlockInsertion.mjx_solver), several times faster there: on
    the contact-rich sets of tests/rollout/test_block.py (6 x 16 policies, 28 successes) its
    outcomes agreed with the native engine's on 96 of 96, as with these settings (BENCHMARKS.md).
  -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" solver="Newton"
          iterations="20" ls_iterations="50" gravity="0 0 0"/>

  <default>
    <!-- Only the explicit pairs below collide: MJX then never tests wall against wall. -->
    <geom contype="0" conaffinity="0"/>
    <!--
      Contact of every pair:
      - solref 8 ms, critically damped: four physics steps per contact time constant, so an
        impact is resolved. At 4 ms (two steps, MuJoCo's minimum) an impact's rebound varied
        from 4% to 24% of its speed with the phase of the step; at 8 ms from 8% to 14%, near
        its limit for small steps (12-13%). Outcomes converge with the step: of 150 random
        K = 1 i-MOGIC policies from Task 2's start, 11 changed success when the step was
        halved and 5 from 1 ms to 0.5 ms (4 ms: 10 and 5); MJX (float32) and MuJoCo C agreed
        on all 120 tried. The price of the softness: a 1 m/s impact sinks 2-3 mm in for a few
        ms, so a block that meets the wall face up to 1.5 mm misaligned at 0.5-1 m/s (3 mm at
        2 m/s) is pushed into the slot instead of jamming (4 ms: 1 mm and 2 mm). The authors'
        10 ms / RK4 settings forgive far more (docs/tasks.md). In a NumPy version of
        the method (10 seeds), Task 1 reached a success rate of 0.70 with 8 ms and 0.39 with
        4 ms; Task 2 0.59 and 0.55.
      - solimp: impedance 0.95 rising to 0.995 within 0.1 mm of penetration. The default
        width (1 mm) is larger than Task 1's 0.25 mm clearance per side; 0.1 mm is not. The
        high final impedance keeps the resting penetration under the largest force the
        policies apply (1100 N, a 2000 N/m spring at Task 3's start distance) at 0.08 mm.
      - friction 0.5, condim 3: dry metal or hard plastic. Friction jams a block that meets
        the wall face misaligned by more than the contact forgives, as it would a real block:
        a 100 N/m x 1000 N/m spring-damper from Task 1's start meets the upper wall 2.3 mm
        off the slot axis and sticks there, at any timestep.
      - margin 0: a contact only where the block truly touches; a margin would act across the
        0.25 mm gap of Task 1 and jam an aligned block.
    -->
    <pair condim="3" friction="0.5 0.5 0.005 0.0001 0.0001" solref="0.008 1"
          solimp="0.95 0.995 0.0001 0.5 2" margin="0"/>
  </default>

  <worldbody>
    <!-- For the rollout video only: a light and a camera looking straight down on the plane. -->
    <light pos="0.4 -0.2 3" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <camera name="overview" pos="0.45 -0.25 1.4" xyaxes="1 0 0 0 1 0"/>
    <geom name="ground" type="plane" pos="0.45 -0.25 -0.06" size="0.8 0.8 0.01" rgba="0.2 0.25 0.3 1"/>
    <geom name="upper_wall" type="box" pos="0.40 0.05 0" size="0.05 0.10 0.06" rgba="0.55 0.55 0.6 1"/>
    <geom name="lower_wall" type="box" pos="0.40 -0.25 0" size="0.05 0.10 0.06" rgba="0.55 0.55 0.6 1"/>
    <geom name="back_wall" type="box" pos="0.50 -0.10 0" size="0.05 0.25 0.06" rgba="0.55 0.55 0.6 1"/>
    <body name="block">
      <joint name="block_x" type="slide" axis="1 0 0" damping="1" armature="0.04"/>
      <joint name="block_y" type="slide" axis="0 1 0" damping="1" armature="0.04"/>
      <geom name="block" type="box" size="0.05 0.049 0.05" mass="2" rgba="0.85 0.45 0.15 1"/>
      <site name="block_centre"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="block" geom2="upper_wall"/>
    <pair geom1="block" geom2="lower_wall"/>
    <pair geom1="block" geom2="back_wall"/>
  </contact>

  <!-- Force in N along x and y. No control limits: clipping the policy's force would break the
       passivity argument behind the stability guarantee. -->
  <actuator>
    <motor name="force_x" joint="block_x" gear="1" ctrllimited="false"/>
    <motor name="force_y" joint="block_y" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
