<!-- A five-lane motorway of 2 km: an on-ramp fed by two ramps whose two lanes narrow to one before
     its acceleration lane joins, and an exit lane to an off-ramp 350 m after the acceleration lane ends. -->
<nodes>
  <node id="m0" x="0" y="0" type="priority"/>
  <node id="mj" x="800" y="0" type="priority" radius="0"/>
  <node id="ma" x="1050" y="0" type="priority" radius="0"/>
  <node id="md" x="1400" y="0" type="priority" radius="0"/>
  <node id="mg" x="1650" y="0" type="priority" radius="0"/>
  <node id="me" x="2000" y="0" type="priority"/>
  <node id="r1" x="150" y="-220" type="priority"/>
  <node id="r2" x="150" y="-60" type="priority"/>
  <node id="rj" x="380" y="-110" type="priority" radius="0"/>
  <node id="rn" x="580" y="-45" type="priority" radius="0"/>
  <node id="off" x="1950" y="-110" type="priority"/>
</nodes>
