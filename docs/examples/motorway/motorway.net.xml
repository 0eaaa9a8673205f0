<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-18T22:16:42.795031+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="motorway.nod.xml"/>
        <edge-files value="motorway.edg.xml"/>
        <connection-files value="motorway.con.xml"/>
    </input>

    <output>
        <output-file value="motorway.net.xml"/>
    </output>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,220.00" convBoundary="0.00,0.00,2000.00,220.00" origBoundary="0.00,-220.00,2000.00,0.00" projParameter="!"/>

    <edge id=":ma_0" function="internal">
        <lane id=":ma_0_0" index="0" speed="25.00" length="0.10" shape="1050.00,205.60 1050.00,205.60"/>
        <lane id=":ma_0_1" index="1" speed="25.00" length="0.10" shape="1050.00,208.80 1050.00,208.80"/>
        <lane id=":ma_0_2" index="2" speed="25.00" length="0.10" shape="1050.00,212.00 1050.00,212.00"/>
        <lane id=":ma_0_3" index="3" speed="25.00" length="0.10" shape="1050.00,215.20 1050.00,215.20"/>
        <lane id=":ma_0_4" index="4" speed="25.00" length="0.10" shape="1050.00,218.40 1050.00,218.40"/>
    </edge>
    <edge id=":md_0" function="internal">
        <lane id=":md_0_0" index="0" speed="25.00" length="0.53" shape="1400.00,205.60 1400.00,202.40"/>
        <lane id=":md_0_1" index="1" speed="25.00" length="0.53" shape="1400.00,205.60 1400.00,205.60"/>
        <lane id=":md_0_2" index="2" speed="25.00" length="0.53" shape="1400.00,208.80 1400.00,208.80"/>
        <lane id=":md_0_3" index="3" speed="25.00" length="0.53" shape="1400.00,212.00 1400.00,212.00"/>
        <lane id=":md_0_4" index="4" speed="25.00" length="0.53" shape="1400.00,215.20 1400.00,215.20"/>
        <lane id=":md_0_5" index="5" speed="25.00" length="0.53" shape="1400.00,218.40 1400.00,218.40"/>
    </edge>
    <edge id=":mg_0" function="internal">
        <lane id=":mg_0_0" index="0" speed="23.50" length="43.67" shape="1650.00,202.40 1665.36,202.63 1678.23,203.00 1687.89,203.04 1693.62,202.30"/>
    </edge>
    <edge id=":mg_1" function="internal">
        <lane id=":mg_1_0" index="0" speed="25.00" length="43.64" shape="1650.00,205.60 1693.64,205.60"/>
        <lane id=":mg_1_1" index="1" speed="25.00" length="43.64" shape="1650.00,208.80 1693.64,208.80"/>
        <lane id=":mg_1_2" index="2" speed="25.00" length="43.64" shape="1650.00,212.00 1693.64,212.00"/>
        <lane id=":mg_1_3" index="3" speed="25.00" length="43.64" shape="1650.00,215.20 1693.64,215.20"/>
        <lane id=":mg_1_4" index="4" speed="25.00" length="43.64" shape="1650.00,218.40 1693.64,218.40"/>
    </edge>
    <edge id=":mj_0" function="internal">
        <lane id=":mj_0_0" index="0" speed="23.50" length="78.23" shape="721.78,202.37 731.85,202.80 751.48,202.76 775.81,202.54 800.00,202.40"/>
    </edge>
    <edge id=":mj_1" function="internal">
        <lane id=":mj_1_0" index="0" speed="25.00" length="78.22" shape="721.78,205.60 800.00,205.60"/>
        <lane id=":mj_1_1" index="1" speed="25.00" length="78.22" shape="721.78,208.80 800.00,208.80"/>
        <lane id=":mj_1_2" index="2" speed="25.00" length="78.22" shape="721.78,212.00 800.00,212.00"/>
        <lane id=":mj_1_3" index="3" speed="25.00" length="78.22" shape="721.78,215.20 800.00,215.20"/>
        <lane id=":mj_1_4" index="4" speed="25.00" length="78.22" shape="721.78,218.40 800.00,218.40"/>
    </edge>
    <edge id=":rj_0" function="internal">
        <lane id=":rj_0_0" index="0" speed="22.00" length="5.80" shape="375.98,106.31 377.53,106.56 378.68,106.00 379.86,105.38 381.48,105.44"/>
    </edge>
    <edge id=":rj_1" function="internal">
        <lane id=":rj_1_0" index="0" speed="10.44" length="5.07" shape="375.63,109.31 377.08,108.85 378.09,108.41 379.08,108.21 380.49,108.48"/>
    </edge>
    <edge id=":rn_0" function="internal">
        <lane id=":rn_0_0" index="0" speed="22.00" length="0.54" shape="580.71,173.55 580.19,173.41"/>
    </edge>

    <edge id="119257906" from="r1" to="rj" priority="5">
        <lane id="119257906_0" index="0" speed="22.00" length="249.73" shape="150.69,-1.44 375.98,106.31"/>
    </edge>
    <edge id="119257907" from="r2" to="rj" priority="5">
        <lane id="119257907_0" index="0" speed="22.00" length="231.25" shape="149.66,158.44 375.63,109.31"/>
    </edge>
    <edge id="119257908" from="rj" to="rn" priority="5">
        <lane id="119257908_0" index="0" speed="22.00" length="210.52" acceleration="1" shape="381.48,105.44 581.70,170.50"/>
        <lane id="119257908_1" index="1" speed="22.00" length="210.52" shape="380.49,108.48 580.71,173.55"/>
    </edge>
    <edge id="119257909" from="rn" to="mj" priority="5">
        <lane id="119257909_0" index="0" speed="22.00" length="144.53" shape="580.19,173.41 721.78,202.37"/>
    </edge>
    <edge id="24500112" from="m0" to="mj" priority="10">
        <lane id="24500112_0" index="0" speed="25.00" length="721.78" shape="0.00,205.60 721.78,205.60"/>
        <lane id="24500112_1" index="1" speed="25.00" length="721.78" shape="0.00,208.80 721.78,208.80"/>
        <lane id="24500112_2" index="2" speed="25.00" length="721.78" shape="0.00,212.00 721.78,212.00"/>
        <lane id="24500112_3" index="3" speed="25.00" length="721.78" shape="0.00,215.20 721.78,215.20"/>
        <lane id="24500112_4" index="4" speed="25.00" length="721.78" shape="0.00,218.40 721.78,218.40"/>
    </edge>
    <edge id="24500113" from="ma" to="md" priority="10">
        <lane id="24500113_0" index="0" speed="25.00" length="350.00" shape="1050.00,205.60 1400.00,205.60"/>
        <lane id="24500113_1" index="1" speed="25.00" length="350.00" shape="1050.00,208.80 1400.00,208.80"/>
        <lane id="24500113_2" index="2" speed="25.00" length="350.00" shape="1050.00,212.00 1400.00,212.00"/>
        <lane id="24500113_3" index="3" speed="25.00" length="350.00" shape="1050.00,215.20 1400.00,215.20"/>
        <lane id="24500113_4" index="4" speed="25.00" length="350.00" shape="1050.00,218.40 1400.00,218.40"/>
    </edge>
    <edge id="24500113-AddedOnRampEdge" from="mj" to="ma" priority="10">
        <lane id="24500113-AddedOnRampEdge_0" index="0" speed="25.00" length="250.00" acceleration="1" shape="800.00,202.40 1050.00,202.40"/>
        <lane id="24500113-AddedOnRampEdge_1" index="1" speed="25.00" length="250.00" shape="800.00,205.60 1050.00,205.60"/>
        <lane id="24500113-AddedOnRampEdge_2" index="2" speed="25.00" length="250.00" shape="800.00,208.80 1050.00,208.80"/>
        <lane id="24500113-AddedOnRampEdge_3" index="3" speed="25.00" length="250.00" shape="800.00,212.00 1050.00,212.00"/>
        <lane id="24500113-AddedOnRampEdge_4" index="4" speed="25.00" length="250.00" shape="800.00,215.20 1050.00,215.20"/>
        <lane id="24500113-AddedOnRampEdge_5" index="5" speed="25.00" length="250.00" shape="800.00,218.40 1050.00,218.40"/>
    </edge>
    <edge id="24500114" from="mg" to="me" priority="10">
        <lane id="24500114_0" index="0" speed="25.00" length="306.36" shape="1693.64,205.60 2000.00,205.60"/>
        <lane id="24500114_1" index="1" speed="25.00" length="306.36" shape="1693.64,208.80 2000.00,208.80"/>
        <lane id="24500114_2" index="2" speed="25.00" length="306.36" shape="1693.64,212.00 2000.00,212.00"/>
        <lane id="24500114_3" index="3" speed="25.00" length="306.36" shape="1693.64,215.20 2000.00,215.20"/>
        <lane id="24500114_4" index="4" speed="25.00" length="306.36" shape="1693.64,218.40 2000.00,218.40"/>
    </edge>
    <edge id="24500114-AddedOffRampEdge" from="md" to="mg" priority="10">
        <lane id="24500114-AddedOffRampEdge_0" index="0" speed="25.00" length="250.00" shape="1400.00,202.40 1650.00,202.40"/>
        <lane id="24500114-AddedOffRampEdge_1" index="1" speed="25.00" length="250.00" shape="1400.00,205.60 1650.00,205.60"/>
        <lane id="24500114-AddedOffRampEdge_2" index="2" speed="25.00" length="250.00" shape="1400.00,208.80 1650.00,208.80"/>
        <lane id="24500114-AddedOffRampEdge_3" index="3" speed="25.00" length="250.00" shape="1400.00,212.00 1650.00,212.00"/>
        <lane id="24500114-AddedOffRampEdge_4" index="4" speed="25.00" length="250.00" shape="1400.00,215.20 1650.00,215.20"/>
        <lane id="24500114-AddedOffRampEdge_5" index="5" speed="25.00" length="250.00" shape="1400.00,218.40 1650.00,218.40"/>
    </edge>
    <edge id="4711000" from="mg" to="off" priority="5">
        <lane id="4711000_0" index="0" speed="22.00" length="272.49" shape="1693.62,202.30 1949.45,108.50"/>
    </edge>

    <junction id="m0" type="dead_end" x="0.00" y="220.00" incLanes="" intLanes="" shape="0.00,220.00 0.00,204.00"/>
    <junction id="ma" type="priority" x="1050.00" y="220.00" incLanes="24500113-AddedOnRampEdge_0 24500113-AddedOnRampEdge_1 24500113-AddedOnRampEdge_2 24500113-AddedOnRampEdge_3 24500113-AddedOnRampEdge_4 24500113-AddedOnRampEdge_5" intLanes=":ma_0_0 :ma_0_1 :ma_0_2 :ma_0_3 :ma_0_4" shape="1050.00,220.00 1050.00,200.80 1050.00,220.00" radius="0.00">
        <request index="0" response="00000" foes="00000" cont="0"/>
        <request index="1" response="00000" foes="00000" cont="0"/>
        <request index="2" response="00000" foes="00000" cont="0"/>
        <request index="3" response="00000" foes="00000" cont="0"/>
        <request index="4" response="00000" foes="00000" cont="0"/>
    </junction>
    <junction id="md" type="priority" x="1400.00" y="220.00" incLanes="24500113_0 24500113_1 24500113_2 24500113_3 24500113_4" intLanes=":md_0_0 :md_0_1 :md_0_2 :md_0_3 :md_0_4 :md_0_5" shape="1400.00,220.00 1400.00,204.00 1400.00,220.00" radius="0.00">
        <request index="0" response="000000" foes="000000" cont="0"/>
        <request index="1" response="000000" foes="000000" cont="0"/>
        <request index="2" response="000000" foes="000000" cont="0"/>
        <request index="3" response="000000" foes="000000" cont="0"/>
        <request index="4" response="000000" foes="000000" cont="0"/>
        <request index="5" response="000000" foes="000000" cont="0"/>
    </junction>
    <junction id="me" type="dead_end" x="2000.00" y="220.00" incLanes="24500114_0 24500114_1 24500114_2 24500114_3 24500114_4" intLanes="" shape="2000.00,204.00 2000.00,220.00"/>
    <junction id="mg" type="priority" x="1650.00" y="220.00" incLanes="24500114-AddedOffRampEdge_0 24500114-AddedOffRampEdge_1 24500114-AddedOffRampEdge_2 24500114-AddedOffRampEdge_3 24500114-AddedOffRampEdge_4 24500114-AddedOffRampEdge_5" intLanes=":mg_0_0 :mg_1_0 :mg_1_1 :mg_1_2 :mg_1_3 :mg_1_4" shape="1693.64,220.00 1693.64,204.00 1693.59,203.97 1693.70,203.94 1694.02,203.85 1694.17,203.80 1693.07,200.80 1684.35,203.37 1677.70,204.09 1672.03,203.58 1666.24,202.45 1659.26,201.31 1650.00,200.80 1650.00,220.00" radius="0.00">
        <request index="0" response="000000" foes="000000" cont="0"/>
        <request index="1" response="000000" foes="000000" cont="0"/>
        <request index="2" response="000000" foes="000000" cont="0"/>
        <request index="3" response="000000" foes="000000" cont="0"/>
        <request index="4" response="000000" foes="000000" cont="0"/>
        <request index="5" response="000000" foes="000000" cont="0"/>
    </junction>
    <junction id="mj" type="priority" x="800.00" y="220.00" incLanes="119257909_0 24500112_0 24500112_1 24500112_2 24500112_3 24500112_4" intLanes=":mj_0_0 :mj_1_0 :mj_1_1 :mj_1_2 :mj_1_3 :mj_1_4" shape="800.00,220.00 800.00,200.80 787.25,201.15 774.14,201.91 760.86,202.68 747.63,203.03 734.64,202.54 722.10,200.80 721.46,203.94 721.80,203.99 721.82,204.00 721.78,220.00" radius="0.00">
        <request index="0" response="000000" foes="000000" cont="0"/>
        <request index="1" response="000000" foes="000000" cont="0"/>
        <request index="2" response="000000" foes="000000" cont="0"/>
        <request index="3" response="000000" foes="000000" cont="0"/>
        <request index="4" response="000000" foes="000000" cont="0"/>
        <request index="5" response="000000" foes="000000" cont="0"/>
    </junction>
    <junction id="off" type="dead_end" x="1950.00" y="110.00" incLanes="4711000_0" intLanes="" shape="1948.90,107.00 1950.00,110.00"/>
    <junction id="r1" type="dead_end" x="150.00" y="0.00" incLanes="" intLanes="" shape="150.00,0.00 151.38,-2.89"/>
    <junction id="r2" type="dead_end" x="150.00" y="160.00" incLanes="" intLanes="" shape="150.00,160.00 149.32,156.87"/>
    <junction id="rj" type="priority" x="380.00" y="110.00" incLanes="119257906_0 119257907_0" intLanes=":rj_0_0 :rj_1_0" shape="380.00,110.00 381.98,103.91 380.00,104.05 379.28,104.51 378.56,104.95 377.73,105.14 376.67,104.86 375.29,107.75 375.97,110.88 377.48,110.31 378.01,110.03 378.53,109.85 379.16,109.81" radius="0.00">
        <request index="0" response="00" foes="00" cont="0"/>
        <request index="1" response="00" foes="00" cont="0"/>
    </junction>
    <junction id="rn" type="priority" x="580.00" y="175.00" incLanes="119257908_0 119257908_1" intLanes=":rn_0_0" shape="579.87,174.97 580.51,171.84 582.19,168.98 580.22,175.07" radius="0.00">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>

    <connection from="119257906" to="119257908" fromLane="0" toLane="0" via=":rj_0_0" dir="s" state="M"/>
    <connection from="119257907" to="119257908" fromLane="0" toLane="1" via=":rj_1_0" dir="s" state="M"/>
    <connection from="119257908" to="119257909" fromLane="1" toLane="0" via=":rn_0_0" dir="s" state="M"/>
    <connection from="119257909" to="24500113-AddedOnRampEdge" fromLane="0" toLane="0" via=":mj_0_0" dir="s" state="M"/>
    <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="0" toLane="1" via=":mj_1_0" dir="s" state="M"/>
    <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="1" toLane="2" via=":mj_1_1" dir="s" state="M"/>
    <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="2" toLane="3" via=":mj_1_2" dir="s" state="M"/>
    <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="3" toLane="4" via=":mj_1_3" dir="s" state="M"/>
    <connection from="24500112" to="24500113-AddedOnRampEdge" fromLane="4" toLane="5" via=":mj_1_4" dir="s" state="M"/>
    <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="0" toLane="0" via=":md_0_0" dir="s" state="M"/>
    <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="0" toLane="1" via=":md_0_1" dir="s" state="M"/>
    <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="1" toLane="2" via=":md_0_2" dir="s" state="M"/>
    <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="2" toLane="3" via=":md_0_3" dir="s" state="M"/>
    <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="3" toLane="4" via=":md_0_4" dir="s" state="M"/>
    <connection from="24500113" to="24500114-AddedOffRampEdge" fromLane="4" toLane="5" via=":md_0_5" dir="s" state="M"/>
    <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="1" toLane="0" via=":ma_0_0" dir="s" state="M"/>
    <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="2" toLane="1" via=":ma_0_1" dir="s" state="M"/>
    <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="3" toLane="2" via=":ma_0_2" dir="s" state="M"/>
    <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="4" toLane="3" via=":ma_0_3" dir="s" state="M"/>
    <connection from="24500113-AddedOnRampEdge" to="24500113" fromLane="5" toLane="4" via=":ma_0_4" dir="s" state="M"/>
    <connection from="24500114-AddedOffRampEdge" to="4711000" fromLane="0" toLane="0" via=":mg_0_0" dir="R" state="M"/>
    <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="1" toLane="0" via=":mg_1_0" dir="s" state="M"/>
    <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="2" toLane="1" via=":mg_1_1" dir="s" state="M"/>
    <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="3" toLane="2" via=":mg_1_2" dir="s" state="M"/>
    <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="4" toLane="3" via=":mg_1_3" dir="s" state="M"/>
    <connection from="24500114-AddedOffRampEdge" to="24500114" fromLane="5" toLane="4" via=":mg_1_4" dir="s" state="M"/>

    <connection from=":ma_0" to="24500113" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":ma_0" to="24500113" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":ma_0" to="24500113" fromLane="2" toLane="2" dir="s" state="M"/>
    <connection from=":ma_0" to="24500113" fromLane="3" toLane="3" dir="s" state="M"/>
    <connection from=":ma_0" to="24500113" fromLane="4" toLane="4" dir="s" state="M"/>
    <connection from=":md_0" to="24500114-AddedOffRampEdge" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":md_0" to="24500114-AddedOffRampEdge" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":md_0" to="24500114-AddedOffRampEdge" fromLane="2" toLane="2" dir="s" state="M"/>
    <connection from=":md_0" to="24500114-AddedOffRampEdge" fromLane="3" toLane="3" dir="s" state="M"/>
    <connection from=":md_0" to="24500114-AddedOffRampEdge" fromLane="4" toLane="4" dir="s" state="M"/>
    <connection from=":md_0" to="24500114-AddedOffRampEdge" fromLane="5" toLane="5" dir="s" state="M"/>
    <connection from=":mg_0" to="4711000" fromLane="0" toLane="0" dir="R" state="M"/>
    <connection from=":mg_1" to="24500114" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":mg_1" to="24500114" fromLane="1" toLane="1" dir="s" state="M"/>
    <connection from=":mg_1" to="24500114" fromLane="2" toLane="2" dir="s" state="M"/>
    <connection from=":mg_1" to="24500114" fromLane="3" toLane="3" dir="s" state="M"/>
    <connection from=":mg_1" to="24500114" fromLane="4" toLane="4" dir="s" state="M"/>
    <connection from=":mj_0" to="24500113-AddedOnRampEdge" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":mj_1" to="24500113-AddedOnRampEdge" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":mj_1" to="24500113-AddedOnRampEdge" fromLane="1" toLane="2" dir="s" state="M"/>
    <connection from=":mj_1" to="24500113-AddedOnRampEdge" fromLane="2" toLane="3" dir="s" state="M"/>
    <connection from=":mj_1" to="24500113-AddedOnRampEdge" fromLane="3" toLane="4" dir="s" state="M"/>
    <connection from=":mj_1" to="24500113-AddedOnRampEdge" fromLane="4" toLane="5" dir="s" state="M"/>
    <connection from=":rj_0" to="119257908" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":rj_1" to="119257908" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":rn_0" to="119257909" fromLane="0" toLane="0" dir="s" state="M"/>

</net>
