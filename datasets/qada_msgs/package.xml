<?xml version="1.0"?>
<package format="3">
  <name>qada_msgs</name>
  <version>0.1.0</version>
  <description>Quadrant RSS of QADA visible-light receivers (one message per epoch, or per LED).</description>
  <maintainer email="qada-gtsam@example.org">qada-gtsam developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
</package>
