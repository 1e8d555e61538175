<?xml version="1.0"?>
<!--
  cnfctl socket (docs/environment.md, "Scene"): a square through-hole of 0.05 m x 0.05 m framed by four boxes of
  0.1 x 0.05 x 0.05 m in a pinwheel (outer square 0.15 m x 0.15 m, height 0.05 m), total mass 0.05 kg.
  Link frame = the reference point = bottom centre of the hole; the hole axis is +z (it opens towards
  +z). The inertial frame sits at the ring's centre of mass, 0.025 m above the reference point.
  Inertia: four 0.0125 kg boxes about the common centre (products of inertia cancel by symmetry).
  Friction is set by the environment from conf/env/dual_arm.yaml (key `friction`).
-->
<robot name="cnfctl_socket">
  <link name="socket">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.1458e-4" ixy="0" ixz="0" iyy="1.1458e-4" iyz="0" izz="2.0833e-4"/>
    </inertial>
    <visual>
      <origin xyz="0.025 0.05 0.025" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.05"/></geometry>
      <material name="socket_red"><color rgba="0.85 0.2 0.15 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.05 -0.025 0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.1 0.05"/></geometry>
      <material name="socket_red"/>
    </visual>
    <visual>
      <origin xyz="-0.025 -0.05 0.025" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.05"/></geometry>
      <material name="socket_red"/>
    </visual>
    <visual>
      <origin xyz="-0.05 0.025 0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.1 0.05"/></geometry>
      <material name="socket_red"/>
    </visual>
    <collision>
      <origin xyz="0.025 0.05 0.025" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.05 -0.025 0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.1 0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.025 -0.05 0.025" rpy="0 0 0"/>
      <geometry><box size="0.1 0.05 0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.05 0.025 0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.1 0.05"/></geometry>
    </collision>
  </link>
</robot>
