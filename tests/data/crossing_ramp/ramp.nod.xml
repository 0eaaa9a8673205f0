<nodes>
  <node id="entry" x="0.0" y="0.0" type="priority"/>
  <node id="join" x="586.0" y="0.0" type="priority" radius="0.0"/>
  <node id="ramp_entry" x="251.35" y="-29.8" type="priority"/>
  <node id="ramp_narrow" x="418.68" y="-7.45" type="priority" radius="0.0"/>
  <node id="end" x="942.0" y="0.0" type="priority"/>
</nodes>
