<!--
  A 7-DOF arm holding a cylindrical peg above a square hole: the peg-in-hole task of Khader et al.
  (RA-L 2021, sec. V-B), written for imogic_jax.

  Kinematics: the Franka Emika Panda's modified Denavit-Hartenberg parameters (Craig convention,
  frame i relative to frame i-1 is Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i)), as published in
  Franka Emika's documentation, "Robot and interface specifications", section "Denavit-Hartenberg
  parameters":
      joint   a (m)     d (m)    alpha (rad)
        1     0         0.333    0
        2     0         0        -pi/2
        3     0         0.316    pi/2
        4     0.0825    0        pi/2
        5    -0.0825    0.384    -pi/2
        6     0         0        pi/2
        7     0.088     0        pi/2
     flange   0         0.107    0
  Each body below sits at pos = (a, -sin(alpha) d, cos(alpha) d), quat = Rx(alpha) in its parent,
  and turns about its own z axis. Joint ranges are the Panda's published limits (same source).

  Dynamics: the link masses are the Panda's (4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74 kg); each
  link's centre of mass and inertia are those of its capsule (inertiafromgeom), a plausible
  stand-in for the real distribution. Armature 0.1 kg m^2 on every joint (the order of a geared
  motor's reflected inertia) is what makes 100 Hz torque control of the wrist possible: without
  it the apparent inertia about the peg's axis at the start is 7e-4 kg m^2, and a 20 N m/rad
  rotational spring has omega dt = 1.7 under the 10 ms zero-order hold (unstable); with it,
  0.067 kg m^2 and omega dt = 0.17. Joint damping 0.1 N m s/rad is a small viscous friction that
  the controller does not compensate (it only dissipates).

  Actuation: one motor per joint, gear 1, no control limits: the controller's joint torques
  (J_A^T u + null-space damping) go straight in, so the policy's wrench is applied exactly and
  the Lyapunov argument is not broken by saturation. Gravity is compensated by the plant at
  every physics step (gravcomp="1" on every moving body), as a torque-controlled arm's own
  1 kHz gravity loop does (Franka, KUKA): the held controller then exchanges energy with the
  arm exactly as imogic_jax.passivity books it (operational_space.py says why and what was
  measured).

  Collisions: the arm's capsules collide with nothing (contype = conaffinity = 0 on every geom);
  only the explicit <contact><pair> list below is tested, peg vs the four walls and peg vs table,
  so that MJX checks exactly those five pairs.

  Angles are in radians (the compiler's default is degrees: joint ranges written in radians would
  otherwise become limits of a few degrees).
-->
<mujoco model="arm7_peg_in_hole">
  <compiler angle="radian" autolimits="true" inertiafromgeom="auto"/>

  <!--
    2 ms step with implicitfast: the coarse end of MuJoCo's 0.5-2 ms range for contact-rich
    manipulation, chosen because MJX's cost grows with the number of physics steps; halving it
    changes no scripted policy's outcome (tests/tasks/test_peg.py). At the fastest scripted
    policy's 1 m/s the peg moves 2 mm per step, a tenth of the 20 mm walls. Elliptic cones model
    Coulomb friction without the pyramidal cone's anisotropy while the peg slides on the rim.
    Newton needs at most 7 iterations in the scripted rollouts; the caps (30, line search 10)
    bound MJX's fixed-iteration loops.
  -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" solver="Newton"
          iterations="30" ls_iterations="10" gravity="0 0 -9.81"/>

  <default>
    <joint type="hinge" axis="0 0 1" limited="true" damping="0.1" armature="0.1"/>
    <geom contype="0" conaffinity="0" rgba="0.85 0.85 0.88 1"/>
    <motor gear="1" ctrllimited="false"/>
    <!--
      Contact for a 1 mm radial clearance: solref time constant 4 ms, twice the step (the least
      MuJoCo integrates stably), makes contacts stiff: at rest under a 200 N press the peg sinks
      under 0.01 mm. solimp width 0.2 mm, well under the clearance, so that the soft layer never
      spans the gap (the default width, 1 mm, would fill it). Friction 0.3 (sliding only, condim
      3), machined or plastic parts: friction on the rim decides which springs slide in. Measured
      with diagonal springs from the start (translation N/m): at 0.3, (500, 500, 50),
      (1000, 1000, 50), (2000, 2000, 100) and (2000, 2000, 300) insert 28-30 mm; at 0.5,
      (2000, 2000, 300) stalls on the rim; at 1.0 (MuJoCo's default), (500, 500, 50) does too.
    -->
    <pair condim="3" friction="0.3 0.3 0.005 0.0001 0.0001" solref="0.004 1"
          solimp="0.95 0.99 0.0002 0.5 2"/>
  </default>

  <asset>
    <!--
      The peg: a 16-sided prism approximating the 24 mm radius, 50 mm long cylinder (MJX has no
      cylinder-box collision; convex meshes should stay at or under 32 vertices). Vertices lie on
      the 24 mm circle at k * 22.5 degrees, so that the peg's extent along the hole's x and y axes
      is exactly 24 mm: a 1 mm radial clearance to the 25 mm half-width hole.
    -->
    <mesh name="peg_prism" vertex="
       0.024000  0.000000 -0.025   0.022173  0.009184 -0.025   0.016971  0.016971 -0.025
       0.009184  0.022173 -0.025   0.000000  0.024000 -0.025  -0.009184  0.022173 -0.025
      -0.016971  0.016971 -0.025  -0.022173  0.009184 -0.025  -0.024000  0.000000 -0.025
      -0.022173 -0.009184 -0.025  -0.016971 -0.016971 -0.025  -0.009184 -0.022173 -0.025
       0.000000 -0.024000 -0.025   0.009184 -0.022173 -0.025   0.016971 -0.016971 -0.025
       0.022173 -0.009184 -0.025
       0.024000  0.000000  0.025   0.022173  0.009184  0.025   0.016971  0.016971  0.025
       0.009184  0.022173  0.025   0.000000  0.024000  0.025  -0.009184  0.022173  0.025
      -0.016971  0.016971  0.025  -0.022173  0.009184  0.025  -0.024000  0.000000  0.025
      -0.022173 -0.009184  0.025  -0.016971 -0.016971  0.025  -0.009184 -0.022173  0.025
       0.000000 -0.024000  0.025   0.009184 -0.022173  0.025   0.016971 -0.016971  0.025
       0.022173 -0.009184  0.025"/>
  </asset>

  <worldbody>
    <light pos="0.5 0 2" dir="0 0 -1"/>
    <camera name="overview" pos="1.3 -0.9 0.8" xyaxes="0.57 0.82 0 -0.25 0.17 0.95"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.01" rgba="0.3 0.3 0.3 1"/>
    <geom name="link0" type="capsule" fromto="0 0 0 0 0 0.14" size="0.07"/>

    <body name="link1" gravcomp="1" pos="0 0 0.333">
      <joint name="joint1" range="-2.8973 2.8973"/>
      <geom type="capsule" fromto="0 0 -0.19 0 0 0" size="0.06" mass="4.97"/>
      <body name="link2" gravcomp="1" quat="0.70710678 -0.70710678 0 0">
        <joint name="joint2" range="-1.7628 1.7628"/>
        <geom type="capsule" fromto="0 0 0 0 -0.15 0" size="0.06" mass="0.65"/>
        <body name="link3" gravcomp="1" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0">
          <joint name="joint3" range="-2.8973 2.8973"/>
          <geom type="capsule" fromto="0 0 -0.15 0.0825 0 0" size="0.055" mass="3.23"/>
          <body name="link4" gravcomp="1" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0">
            <joint name="joint4" range="-3.0718 -0.0698"/>
            <geom type="capsule" fromto="0 0 0 -0.0825 0.15 0" size="0.055" mass="3.59"/>
            <body name="link5" gravcomp="1" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0">
              <joint name="joint5" range="-2.8973 2.8973"/>
              <geom type="capsule" fromto="0 0 -0.23 0 0 0" size="0.05" mass="1.23"/>
              <body name="link6" gravcomp="1" quat="0.70710678 0.70710678 0 0">
                <joint name="joint6" range="-0.0175 3.7525"/>
                <geom type="capsule" fromto="0 0 0 0.088 0 0" size="0.045" mass="1.67"/>
                <body name="link7" gravcomp="1" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0">
                  <joint name="joint7" range="-2.8973 2.8973"/>
                  <geom type="capsule" fromto="0 0 -0.02 0 0 0.08" size="0.04" mass="0.74"/>
                  <!--
                    The flange (d = 0.107) carries a holder (visual only) and the peg, rigidly;
                    0.3 kg for both, as a solid cylinder of radius 30 mm and length 100 mm.
                  -->
                  <body name="peg" gravcomp="1" pos="0 0 0.107">
                    <inertial pos="0 0 0.05" mass="0.3" diaginertia="3.2e-4 3.2e-4 1.35e-4"/>
                    <geom name="holder" type="capsule" fromto="0 0 0.01 0 0 0.035" size="0.03"
                          rgba="0.2 0.2 0.25 1"/>
                    <geom name="peg" type="mesh" mesh="peg_prism" pos="0 0 0.075"
                          rgba="0.8 0.5 0.2 1"/>
                    <!--
                      Control site at the peg tip. Turned by pi about x from the flange, so that
                      its z axis runs from the tip back along the peg: with the peg pointing down
                      its axes are the world's, and so the goal frame's (see the goal site).
                    -->
                    <site name="peg_tip" pos="0 0 0.1" quat="0 1 0 0" size="0.004"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!--
      Table top at z = 0.15 (the hole's bottom); the hole at (0.5, 0, 0.15) in front of the arm,
      where it holds the peg pointing down with every joint at least 0.67 rad (joint 4) inside
      its range, at the start as in the hole, far from singular configurations.
    -->
    <geom name="table" type="box" pos="0.5 0 0.075" size="0.25 0.3 0.075"
          rgba="0.55 0.45 0.35 1"/>
    <body name="hole" pos="0.5 0 0.15">
      <!-- Four 20 mm thick walls, 30 mm high, around a square opening of half-width 25 mm. -->
      <geom name="wall_px" type="box" pos="0.035 0 0.015" size="0.01 0.045 0.015"
            rgba="0.3 0.5 0.7 1"/>
      <geom name="wall_nx" type="box" pos="-0.035 0 0.015" size="0.01 0.045 0.015"
            rgba="0.3 0.5 0.7 1"/>
      <geom name="wall_py" type="box" pos="0 0.035 0.015" size="0.025 0.01 0.015"
            rgba="0.3 0.5 0.7 1"/>
      <geom name="wall_ny" type="box" pos="0 -0.035 0.015" size="0.025 0.01 0.015"
            rgba="0.3 0.5 0.7 1"/>
      <!--
        The goal frame: the centre of the hole's bottom, axes along the world's. The bottom is
        fully inserted (30 mm) and a physical stop, so a stable policy that enters the hole comes
        to rest at the goal with no steady contact force and passes the 20 mm success depth with
        10 mm to spare; a goal at exactly 20 mm would be reached only asymptotically, making
        success at the final step a coin flip.
      -->
      <site name="goal" pos="0 0 0" size="0.004" rgba="0 1 0 1"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="peg" geom2="wall_px"/>
    <pair geom1="peg" geom2="wall_nx"/>
    <pair geom1="peg" geom2="wall_py"/>
    <pair geom1="peg" geom2="wall_ny"/>
    <pair geom1="peg" geom2="table"/>
  </contact>

  <actuator>
    <motor name="joint1" joint="joint1"/>
    <motor name="joint2" joint="joint2"/>
    <motor name="joint3" joint="joint3"/>
    <motor name="joint4" joint="joint4"/>
    <motor name="joint5" joint="joint5"/>
    <motor name="joint6" joint="joint6"/>
    <motor name="joint7" joint="joint7"/>
  </actuator>
</mujoco>
