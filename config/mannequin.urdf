<?xml version="1.0"?>
<robot name="mannequin">
  <!-- generated from robot.yaml by mannequin.design.urdf: regenerate with `mannequin urdf`, do not edit -->
  <material name="housing">
    <color rgba="0.35 0.35 0.38 1" />
  </material>
  <material name="rod">
    <color rgba="0.8 0.8 0.82 1" />
  </material>
  <material name="platform">
    <color rgba="0.2 0.35 0.7 1" />
  </material>
  <link name="mannequin_base" />
  <link name="platform_left_link">
    <visual>
      <origin xyz="0.00240783333 0.1223495 0.10642425" rpy="-1.57079633 0 0" />
      <geometry>
        <cylinder radius="0.03" length="0.005" />
      </geometry>
      <material name="platform" />
    </visual>
  </link>
  <joint name="platform_left" type="prismatic">
    <parent link="mannequin_base" />
    <child link="platform_left_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="0" upper="0.069" effort="400" velocity="0.02" />
  </joint>
  <link name="platform_right_link">
    <visual>
      <origin xyz="0.002408 -0.1223495 0.106424583" rpy="-1.57079633 0 -3.14159265" />
      <geometry>
        <cylinder radius="0.03" length="0.005" />
      </geometry>
      <material name="platform" />
    </visual>
  </link>
  <joint name="platform_right" type="prismatic">
    <parent link="mannequin_base" />
    <child link="platform_right_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 -1 0" />
    <limit lower="0" upper="0.069" effort="400" velocity="0.02" />
  </joint>
  <link name="patch_01_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_01_housing_joint" type="fixed">
    <parent link="mannequin_base" />
    <child link="patch_01_housing" />
    <origin xyz="-0.013251 0.036022 0.2382" rpy="0.249072078 0.635388225 2.69688238" />
  </joint>
  <link name="patch_01_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_01" type="prismatic">
    <parent link="patch_01_housing" />
    <child link="patch_01_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_02_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_02_housing_joint" type="fixed">
    <parent link="mannequin_base" />
    <child link="patch_02_housing" />
    <origin xyz="0.000682 0.000988 0.23293" rpy="1.77647184e-06 1.05809299 2.03859052e-06" />
  </joint>
  <link name="patch_02_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_02" type="prismatic">
    <parent link="patch_02_housing" />
    <child link="patch_02_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_03_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_03_housing_joint" type="fixed">
    <parent link="mannequin_base" />
    <child link="patch_03_housing" />
    <origin xyz="-0.013251 -0.036022 0.2382" rpy="-0.249066238 0.635388921 -2.69687424" />
  </joint>
  <link name="patch_03_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_03" type="prismatic">
    <parent link="patch_03_housing" />
    <child link="patch_03_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_04_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_04_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_04_housing" />
    <origin xyz="0.000842 0.04323 0.183987" rpy="0.488450514 -1.32822702 2.81000973" />
  </joint>
  <link name="patch_04_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_04" type="prismatic">
    <parent link="patch_04_housing" />
    <child link="patch_04_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_05_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_05_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_05_housing" />
    <origin xyz="0.016058 0.12328 0.149534" rpy="-0.698918666 0.0152415795 -0.308475272" />
  </joint>
  <link name="patch_05_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_05" type="prismatic">
    <parent link="patch_05_housing" />
    <child link="patch_05_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_06_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_06_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_06_housing" />
    <origin xyz="-0.040712 0.065551 0.174618" rpy="-1.3909889 -0.0490596307 1.53829911" />
  </joint>
  <link name="patch_06_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_06" type="prismatic">
    <parent link="patch_06_housing" />
    <child link="patch_06_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_07_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_07_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_07_housing" />
    <origin xyz="0.03312 0.077483 0.067019" rpy="2.95075805 -1.11038359 0.968991871" />
  </joint>
  <link name="patch_07_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_07" type="prismatic">
    <parent link="patch_07_housing" />
    <child link="patch_07_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_08_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_08_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_08_housing" />
    <origin xyz="0.05199 0.067394 0.05644" rpy="-1.54897314 0.605660205 -1.26280555" />
  </joint>
  <link name="patch_08_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_08" type="prismatic">
    <parent link="patch_08_housing" />
    <child link="patch_08_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_09_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_09_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_09_housing" />
    <origin xyz="0.057977 0.056544 0.077394" rpy="-1.26988747 0.0671605198 -0.873371181" />
  </joint>
  <link name="patch_09_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_09" type="prismatic">
    <parent link="patch_09_housing" />
    <child link="patch_09_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_10_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_10_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_10_housing" />
    <origin xyz="-0.037751 0.053008 0.115604" rpy="-3.09548644 -1.32749079 3.05562156" />
  </joint>
  <link name="patch_10_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_10" type="prismatic">
    <parent link="patch_10_housing" />
    <child link="patch_10_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_11_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_11_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_11_housing" />
    <origin xyz="-0.03035 0.106667 0.133333" rpy="3.08492798 -0.771077514 2.36418699" />
  </joint>
  <link name="patch_11_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_11" type="prismatic">
    <parent link="patch_11_housing" />
    <child link="patch_11_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_12_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_12_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_12_housing" />
    <origin xyz="-0.013848 0.202445 0.109744" rpy="2.16188241 1.27173071 -0.228249218" />
  </joint>
  <link name="patch_12_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_12" type="prismatic">
    <parent link="patch_12_housing" />
    <child link="patch_12_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_13_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_13_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_13_housing" />
    <origin xyz="0.006873 0.26996 0.036545" rpy="2.37909519 0.616139339 -3.13139991" />
  </joint>
  <link name="patch_13_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_13" type="prismatic">
    <parent link="patch_13_housing" />
    <child link="patch_13_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_14_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_14_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_14_housing" />
    <origin xyz="-0.01866 0.206659 0.072617" rpy="-0.970577238 -1.41676468 -0.0170458147" />
  </joint>
  <link name="patch_14_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_14" type="prismatic">
    <parent link="patch_14_housing" />
    <child link="patch_14_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_15_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_15_housing_joint" type="fixed">
    <parent link="platform_left_link" />
    <child link="patch_15_housing" />
    <origin xyz="0.003355 0.195973 0.100256" rpy="-1.0446568 0.127363621 -0.0420421222" />
  </joint>
  <link name="patch_15_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_15" type="prismatic">
    <parent link="patch_15_housing" />
    <child link="patch_15_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_16_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_16_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_16_housing" />
    <origin xyz="0.000841 -0.04323 0.183988" rpy="-0.488471773 -1.3282477 -2.80998941" />
  </joint>
  <link name="patch_16_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_16" type="prismatic">
    <parent link="patch_16_housing" />
    <child link="patch_16_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_17_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_17_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_17_housing" />
    <origin xyz="0.016059 -0.123281 0.149533" rpy="0.698888287 0.0153204495 0.308377071" />
  </joint>
  <link name="patch_17_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_17" type="prismatic">
    <parent link="patch_17_housing" />
    <child link="patch_17_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_18_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_18_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_18_housing" />
    <origin xyz="-0.040712 -0.065551 0.174618" rpy="1.39098798 -0.0490507054 -1.53830373" />
  </joint>
  <link name="patch_18_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_18" type="prismatic">
    <parent link="patch_18_housing" />
    <child link="patch_18_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_19_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_19_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_19_housing" />
    <origin xyz="0.03312 -0.077483 0.067019" rpy="-2.95077625 -1.11038869 -0.968974401" />
  </joint>
  <link name="patch_19_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_19" type="prismatic">
    <parent link="patch_19_housing" />
    <child link="patch_19_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_20_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_20_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_20_housing" />
    <origin xyz="0.05199 -0.067394 0.05644" rpy="1.54897437 0.605659015 1.26280723" />
  </joint>
  <link name="patch_20_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_20" type="prismatic">
    <parent link="patch_20_housing" />
    <child link="patch_20_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_21_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_21_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_21_housing" />
    <origin xyz="0.057977 -0.056544 0.077394" rpy="1.26988781 0.0671551177 0.873373533" />
  </joint>
  <link name="patch_21_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_21" type="prismatic">
    <parent link="patch_21_housing" />
    <child link="patch_21_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_22_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_22_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_22_housing" />
    <origin xyz="-0.037751 -0.053008 0.115604" rpy="3.09549834 -1.32749093 -3.05563382" />
  </joint>
  <link name="patch_22_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_22" type="prismatic">
    <parent link="patch_22_housing" />
    <child link="patch_22_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_23_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_23_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_23_housing" />
    <origin xyz="-0.03035 -0.106667 0.133333" rpy="-3.08492241 -0.771080221 -2.36419193" />
  </joint>
  <link name="patch_23_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_23" type="prismatic">
    <parent link="patch_23_housing" />
    <child link="patch_23_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_24_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_24_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_24_housing" />
    <origin xyz="-0.013848 -0.202444 0.109748" rpy="2.16210108 -1.27170723 -2.91352895" />
  </joint>
  <link name="patch_24_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_24" type="prismatic">
    <parent link="patch_24_housing" />
    <child link="patch_24_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_25_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_25_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_25_housing" />
    <origin xyz="0.006873 -0.26996 0.036545" rpy="2.37911948 -0.616174066 -0.0102376959" />
  </joint>
  <link name="patch_25_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_25" type="prismatic">
    <parent link="patch_25_housing" />
    <child link="patch_25_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_26_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_26_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_26_housing" />
    <origin xyz="-0.018659 -0.206659 0.072617" rpy="-0.970631839 1.41677388 -3.12457912" />
  </joint>
  <link name="patch_26_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_26" type="prismatic">
    <parent link="patch_26_housing" />
    <child link="patch_26_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="patch_27_housing">
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0" />
      <geometry>
        <box size="0.01 0.02 0.04" />
      </geometry>
      <material name="housing" />
    </visual>
  </link>
  <joint name="patch_27_housing_joint" type="fixed">
    <parent link="platform_right_link" />
    <child link="patch_27_housing" />
    <origin xyz="0.003356 -0.195973 0.100256" rpy="1.04465519 0.12735699 0.0420387761" />
  </joint>
  <link name="patch_27_rod">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.002" length="0.02" />
      </geometry>
      <material name="rod" />
    </visual>
  </link>
  <joint name="patch_27" type="prismatic">
    <parent link="patch_27_housing" />
    <child link="patch_27_rod" />
    <origin xyz="0 0 0.04" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="0" upper="0.02" effort="30" velocity="0.01" />
  </joint>
  <link name="scanner" />
  <joint name="scanner_joint" type="fixed">
    <parent link="mannequin_base" />
    <child link="scanner" />
    <origin xyz="0 0 0" rpy="0 0 0" />
  </joint>
</robot>
