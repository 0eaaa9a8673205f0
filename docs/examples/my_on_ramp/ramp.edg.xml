<edges>
  <edge id="main_in" from="west" to="gore" numLanes="2" speed="27.8"/>
  <edge id="onramp" from="ramp_start" to="gore" numLanes="1" speed="22.2"/>
  <edge id="merge_area" from="gore" to="taper" numLanes="3" speed="27.8"/>
  <edge id="main_out" from="taper" to="east" numLanes="2" speed="27.8"/>
</edges>
