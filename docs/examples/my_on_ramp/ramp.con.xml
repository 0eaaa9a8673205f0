<connections>
  <connection from="main_in" to="merge_area" fromLane="0" toLane="1"/>
  <connection from="main_in" to="merge_area" fromLane="1" toLane="2"/>
  <connection from="onramp" to="merge_area" fromLane="0" toLane="0"/>
  <connection from="merge_area" to="main_out" fromLane="1" toLane="0"/>
  <connection from="merge_area" to="main_out" fromLane="2" toLane="1"/>
</connections>
