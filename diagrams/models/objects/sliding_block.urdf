<?xml version="1.0"?>
<!-- A hand-written example of a user-supplied object model (URDF): a rail
     welded to the world with a block sliding along it (x). Used by tests of
     get_object("<path>.urdf"). -->
<robot name="sliding_block">
  <link name="world"/>
  <link name="rail">
    <inertial><mass value="1.0"/><inertia ixx="1e-3" iyy="1e-2" izz="1e-2" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.01"/><geometry><box size="0.4 0.06 0.02"/></geometry>
      <material name="rail_gray"><color rgba="0.4 0.4 0.4 1"/></material></visual>
  </link>
  <link name="block">
    <inertial><mass value="0.2"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.045"/><geometry><box size="0.08 0.08 0.05"/></geometry>
      <material name="block_orange"><color rgba="0.9 0.5 0.1 1"/></material></visual>
    <collision><origin xyz="0 0 0.045"/><geometry><box size="0.08 0.08 0.05"/></geometry></collision>
  </link>
  <joint name="rail_weld" type="fixed">
    <parent link="world"/><child link="rail"/>
    <origin xyz="0.6 0 0"/>
  </joint>
  <joint name="block_slide" type="prismatic">
    <parent link="rail"/><child link="block"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.15" upper="0.15" effort="0" velocity="1"/>
    <dynamics damping="1.0"/>
  </joint>
</robot>
