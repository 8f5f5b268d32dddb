<?xml version="1.0"?>
<!--
  Hyper-redundant snake robot: a serial chain of N revolute joints and N cylindrical links.

  Rendered by hyperik_pin.urdf.render_snake_urdf (xacro 2.x from PyPI, no ROS needed;
  this file uses no $(find ...)). It can also be rendered by hand:
      xacro snake.urdf.xacro joints:=3 link_lengths:="0.5 0.4 0.3" limits:="none 1.0 1.0"

  Arguments
    name          robot name                                              (default snake)
    joints        number of revolute joints N >= 1                        (default 5)
    plane         xz: every axis is (0,-1,0), the snake stays in the x-z plane;
                  3d: odd joints 1,3,5,... pitch about (0,-1,0), even joints yaw about (0,0,1)
    link_lengths  N space-separated lengths L_k > 0 [m]
    link_radius   cylinder radius r >= 0 [m] of every link                (default 0.01)
    limits        N space-separated tokens: a number L > 0 means [-L, L] [rad];
                  "none" means unlimited and is written as [-1e6, 1e6] (readers treat
                  |limit| >= 1e5 as unlimited). Joints stay "revolute" on purpose:
                  Pinocchio turns "continuous" joints into 2-dim (cos, sin) joints.
    base_rpy      fixed roll pitch yaw [rad] of joint_1 with respect to base_link (default 0 0 0)

  Structure and convention (SPEC section 2): in the zero configuration the snake is stretched
  along +x from the origin; a positive angle turns the next link from +x toward +z.
    base_link -joint_1(rpy=base_rpy)-> link_1 -joint_2(xyz=L_1 0 0)-> link_2 ... link_N
    link_N -tip_joint(fixed, xyz=L_N 0 0)-> tip
  Link k carries a visual and a collision cylinder of radius r and length L_k centred at
  (L_k/2, 0, 0) with its axis along the link's x (rpy 0 pi/2 0), and a small inertial
  (mass 0.1 kg, inertia of a solid cylinder, each diagonal entry at least 1e-6 kg m^2).
  No <capsule> elements: urdfdom drops them silently.

  Quirks of xacro 2.1.1 this file works around: the root element's own attributes are
  evaluated before any xacro:arg, so <robot name="$(arg name)"> fails without a mapping;
  xacro:attribute sets the name once the args exist.
  xacro has no loops; the chain is built by the recursive macro "snake_links", which splits
  k = first..last in two halves down to single joints ("snake_link"): a recursion log2(N)
  deep, where one macro calling itself for k + 1 nests N scopes (every property lookup walks
  them: 11 s at 200 joints, 33 s at 300, and Python's recursion limit before 250).
  List comprehensions and lambdas do not work inside ${...} (xacro evaluates with a
  restricted symbol table), hence list(map(...)).
-->
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <!-- Arguments (documented above); a mapping given by the caller overrides the default. -->
  <xacro:arg name="name" default="snake"/>
  <xacro:arg name="joints" default="5"/>
  <xacro:arg name="plane" default="xz"/>
  <xacro:arg name="link_lengths" default="0.5 0.5 0.5 0.5 0.5"/>
  <xacro:arg name="link_radius" default="0.01"/>
  <xacro:arg name="limits" default="none none none none none"/>
  <xacro:arg name="base_rpy" default="0 0 0"/>
  <xacro:attribute name="name" value="${xacro.arg('name')}"/>

  <xacro:property name="n_joints" value="${int(xacro.arg('joints'))}"/>
  <xacro:property name="plane" value="${xacro.arg('plane')}"/>
  <xacro:property name="lengths" value="${list(map(float, xacro.arg('link_lengths').split()))}"/>
  <xacro:property name="radius" value="${float(xacro.arg('link_radius'))}"/>
  <xacro:property name="limit_tokens" value="${xacro.arg('limits').split()}"/>
  <xacro:property name="rpy" value="${list(map(float, xacro.arg('base_rpy').split()))}"/>
  <xacro:property name="unlimited" value="1000000.0"/>
  <xacro:property name="link_mass" value="0.1"/>
  <xacro:property name="min_inertia" value="1e-06"/>

  <!-- Argument checks (the Python caller validates too; these guard hand rendering). -->
  <xacro:if value="${n_joints &lt; 1}">${xacro.fatal('joints must be >= 1, got', n_joints)}</xacro:if>
  <xacro:if value="${plane not in ['xz', '3d']}">${xacro.fatal('plane must be xz or 3d, got', plane)}</xacro:if>
  <xacro:if value="${len(lengths) != n_joints}">${xacro.fatal('link_lengths needs', n_joints, 'values, got', len(lengths))}</xacro:if>
  <xacro:if value="${not min(lengths) > 0.0}">${xacro.fatal('link_lengths must be > 0, got', min(lengths), 'for joint', lengths.index(min(lengths)) + 1)}</xacro:if>
  <xacro:if value="${not radius >= 0.0}">${xacro.fatal('link_radius must be >= 0, got', radius)}</xacro:if>
  <xacro:if value="${len(limit_tokens) != n_joints}">${xacro.fatal('limits needs', n_joints, 'tokens (a number or none), got', len(limit_tokens))}</xacro:if>
  <xacro:if value="${len(rpy) != 3}">${xacro.fatal('base_rpy needs 3 values, got', len(rpy))}</xacro:if>

  <!-- Joint k (1-based) and link k; tip_joint and tip after link N. -->
  <xacro:macro name="snake_link" params="k">
    <xacro:property name="length" value="${lengths[k - 1]}"/>
    <xacro:property name="token" value="${limit_tokens[k - 1]}"/>
    <xacro:property name="limit" value="${unlimited if str(token).lower() == 'none' else float(token)}"/>
    <xacro:if value="${not limit > 0.0}">${xacro.fatal('limit of joint', k, 'must be > 0 or none, got', token)}</xacro:if>
    <joint name="joint_${k}" type="revolute">
      <xacro:if value="${k == 1}">
        <parent link="base_link"/>
        <origin xyz="0 0 0" rpy="${rpy[0]} ${rpy[1]} ${rpy[2]}"/>
      </xacro:if>
      <xacro:if value="${k > 1}">
        <parent link="link_${k - 1}"/>
        <origin xyz="${lengths[k - 2]} 0 0" rpy="0 0 0"/>
      </xacro:if>
      <child link="link_${k}"/>
      <axis xyz="${'0 0 1' if plane == '3d' and k % 2 == 0 else '0 -1 0'}"/>
      <limit lower="${-limit}" upper="${limit}" effort="100" velocity="10"/>
    </joint>
    <link name="link_${k}">
      <inertial>
        <origin xyz="${length / 2} 0 0" rpy="0 0 0"/>
        <mass value="${link_mass}"/>
        <inertia ixx="${max(link_mass * radius ** 2 / 2, min_inertia)}" ixy="0" ixz="0"
                 iyy="${max(link_mass * (3 * radius ** 2 + length ** 2) / 12, min_inertia)}" iyz="0"
                 izz="${max(link_mass * (3 * radius ** 2 + length ** 2) / 12, min_inertia)}"/>
      </inertial>
      <visual>
        <origin xyz="${length / 2} 0 0" rpy="0 ${pi / 2} 0"/>
        <geometry>
          <cylinder radius="${radius}" length="${length}"/>
        </geometry>
      </visual>
      <collision>
        <origin xyz="${length / 2} 0 0" rpy="0 ${pi / 2} 0"/>
        <geometry>
          <cylinder radius="${radius}" length="${length}"/>
        </geometry>
      </collision>
    </link>
    <xacro:if value="${k == n_joints}">
      <joint name="tip_joint" type="fixed">
        <parent link="link_${k}"/>
        <child link="tip"/>
        <origin xyz="${length} 0 0" rpy="0 0 0"/>
      </joint>
      <link name="tip"/>
    </xacro:if>
  </xacro:macro>

  <!-- Joints first..last in order: the first half, then the second. -->
  <xacro:macro name="snake_links" params="first last">
    <xacro:if value="${first == last}">
      <xacro:snake_link k="${first}"/>
    </xacro:if>
    <xacro:if value="${first &lt; last}">
      <xacro:snake_links first="${first}" last="${(first + last) // 2}"/>
      <xacro:snake_links first="${(first + last) // 2 + 1}" last="${last}"/>
    </xacro:if>
  </xacro:macro>

  <link name="base_link"/>
  <xacro:snake_links first="1" last="${n_joints}"/>
</robot>
