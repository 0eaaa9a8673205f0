<connections>
  <!-- the two ramps feed the two-lane ramp, whose right lane ends: it narrows to one lane -->
  <connection from="119257906" to="119257908" fromLane="0" toLane="0"/>
  <connection from="119257907" to="119257908" fromLane="0" toLane="1"/>
  <connection from="119257908" to="119257909" fromLane="1" toLane="0"/>
  <!-- the ramp becomes the acceleration lane (lane 0), which ends -->
  <connection from="119257909" to="24500113-AddedOnRampEdge" fromLane="0" toLane="0"/>
  <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="0" toLane="1"/>
  <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="1" toLane="2"/>
  <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="2" toLane="3"/>
  <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="3" toLane="4"/>
  <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="4" toLane="5"/>
  <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="1" toLane="0"/>
  <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="2" toLane="1"/>
  <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="3" toLane="2"/>
  <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="4" toLane="3"/>
  <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="5" toLane="4"/>
  <!-- the exit lane (lane 0) opens from the right lane and leads only to the off-ramp -->
  <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="0" toLane="0"/>
  <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="0" toLane="1"/>
  <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="1" toLane="2"/>
  <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="2" toLane="3"/>
  <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="3" toLane="4"/>
  <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="4" toLane="5"/>
  <connection from="24500114-AddedOffRampEdge" to="4711000" fromLane="0" toLane="0"/>
  <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="1" toLane="0"/>
  <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="2" toLane="1"/>
  <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="3" toLane="2"/>
  <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="4" toLane="3"/>
  <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="5" toLane="4"/>
</connections>
