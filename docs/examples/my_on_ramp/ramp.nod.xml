<nodes>
  <node id="west" x="0" y="0"/>
  <node id="ramp_start" x="180" y="-60"/>
  <node id="gore" x="400" y="0"/>
  <node id="taper" x="650" y="0"/>
  <node id="east" x="1200" y="0"/>
</nodes>
