<?xml version='1.0' encoding='UTF-8'?>
<!-- PlotJuggler layout of one crane (root namespace): File > Load layout, then stream with
     "ROS2 Topic Subscriber" or open a bag (its NAME_0.mcap) with "Data > Load". Series names are
     PlotJuggler's: JointState by joint name (/joint_states/<joint>/position), arrays by index.
     controller_state data: [0] stamp [1] x_ref [2] x_ref_dot [3] s1 [4] s2 [5] S [6] u [7] guard
     (ftsm_crane_control.core.interface.CONTROLLER_STATE_LAYOUT). For a namespaced crane, PlotJuggler
     offers to pick the matching series when the layout's topics are missing. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="crane" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.25;0.25;0.25;0.25" count="4">
     <DockArea name="cart x and reference x_ref [m]">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" top="1.6" bottom="-0.1"/>
       <limitY/>
       <curve name="/joint_states/cart/position" color="#1f77b4"/>
       <curve name="/controller_state/data[1]" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="swing theta [rad]">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" top="0.1" bottom="-0.1"/>
       <limitY/>
       <curve name="/joint_states/swing/position" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="voltage u [V]: voltage_cmd and controller_state u">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" top="10.5" bottom="-10.5"/>
       <limitY/>
       <curve name="/voltage_cmd/data" color="#ff7f0e"/>
       <curve name="/controller_state/data[6]" color="#9467bd"/>
      </plot>
     </DockArea>
     <DockArea name="sliding surface S">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="10" top="1" bottom="-1"/>
       <limitY/>
       <curve name="/controller_state/data[5]" color="#8c564b"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataLoad MCAP"/>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="false"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
   <selected_topics value="/joint_states;/controller_state;/voltage_cmd"/>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <customMathEquations/>
 <snippets/>
</root>
