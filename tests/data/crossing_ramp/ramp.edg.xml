<edges>
  <edge id="motorway" from="entry" to="join" numLanes="3" speed="21.6" priority="10" spreadType="right" width="3.04" shape="0.0,0.0 24.42,0.0 48.83,0.0 73.25,0.0 97.67,0.0 122.08,0.0 146.5,0.0 170.92,0.0 195.33,0.0 219.75,0.0 244.17,0.0 268.58,0.0 293.0,0.0 317.42,0.0 341.83,0.0 366.25,0.0 390.67,0.0 415.08,0.0 439.5,0.0 463.92,0.0 488.33,0.0 512.75,0.0 537.17,0.0 561.58,0.0 586.0,0.0"/>
  <edge id="ramp_wide" from="ramp_entry" to="ramp_narrow" numLanes="2" speed="17.28" priority="5" spreadType="right" width="3.04" shape="251.35,-29.8 418.68,-7.45"/>
  <edge id="ramp" from="ramp_narrow" to="join" numLanes="1" speed="17.28" priority="5" spreadType="right" width="3.04" shape="418.68,-7.45 519.07,-1.19 586.0,0.0"/>
  <edge id="downstream" from="join" to="end" numLanes="3" speed="21.6" priority="10" spreadType="right" width="3.04" shape="586.0,0.0 609.73,0.0 633.47,0.0 657.2,0.0 680.93,0.0 704.67,0.0 728.4,0.0 752.13,0.0 775.87,0.0 799.6,0.0 823.33,0.0 847.07,0.0 870.8,0.0 894.53,0.0 918.27,0.0 942.0,0.0"/>
</edges>
