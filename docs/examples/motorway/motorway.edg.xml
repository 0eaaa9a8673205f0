<!-- Edge ids as netconvert writes them for an OpenStreetMap motorway with guessed ramps. -->
<edges>
  <edge id="24500112" from="m0" to="mj" numLanes="5" speed="25" priority="10"/>
  <edge id="24500113-AddedOnRampEdge" from="mj" to="ma" numLanes="6" speed="25" priority="10"/>
  <edge id="24500113" from="ma" to="md" numLanes="5" speed="25" priority="10"/>
  <edge id="24500114-AddedOffRampEdge" from="md" to="mg" numLanes="6" speed="25" priority="10"/>
  <edge id="24500114" from="mg" to="me" numLanes="5" speed="25" priority="10"/>
  <edge id="4711000" from="mg" to="off" numLanes="1" speed="22" priority="5"/>
  <edge id="119257906" from="r1" to="rj" numLanes="1" speed="22" priority="5"/>
  <edge id="119257907" from="r2" to="rj" numLanes="1" speed="22" priority="5"/>
  <edge id="119257908" from="rj" to="rn" numLanes="2" speed="22" priority="5"/>
  <edge id="119257909" from="rn" to="mj" numLanes="1" speed="22" priority="5"/>
</edges>
