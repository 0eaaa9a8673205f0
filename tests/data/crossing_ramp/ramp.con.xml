<connections>
  <connection from="ramp_wide" to="ramp" fromLane="1" toLane="0"/>
  <connection from="ramp" to="downstream" fromLane="0" toLane="0"/>
  <connection from="motorway" to="downstream" fromLane="0" toLane="0"/>
  <connection from="motorway" to="downstream" fromLane="1" toLane="1"/>
  <connection from="motorway" to="downstream" fromLane="2" toLane="2"/>
</connections>
