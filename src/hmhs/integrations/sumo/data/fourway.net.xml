<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-24T11:09:15.765923+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="fourway.nod.xml"/>
        <edge-files value="fourway.edg.xml"/>
        <connection-files value="fourway.con.xml"/>
    </input>

    <output>
        <output-file value="fourway.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <building_defaults>
        <default.lanewidth value="3.2"/>
    </building_defaults>

    <junctions>
        <no-internal-links value="false"/>
        <no-turnarounds value="true"/>
        <junctions.corner-detail value="5"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="-200.00,-200.00,200.00,200.00" origBoundary="-200.00,-200.00,200.00,200.00" projParameter="!"/>

    <edge id=":C_0" function="internal">
        <lane id=":C_0_0" index="0" speed="8.00" length="4.07" width="3.20" shape="-1.60,7.20 -1.05,3.35 -0.96,3.20"/>
    </edge>
    <edge id=":C_4" function="internal">
        <lane id=":C_4_0" index="0" speed="8.00" length="10.13" width="3.20" shape="-0.96,3.20 0.60,0.60 3.35,-1.05 7.20,-1.60"/>
    </edge>
    <edge id=":C_1" function="internal">
        <lane id=":C_1_0" index="0" speed="13.89" length="14.40" width="3.20" shape="7.20,1.60 -7.20,1.60"/>
    </edge>
    <edge id=":C_2" function="internal">
        <lane id=":C_2_0" index="0" speed="13.89" length="14.40" width="3.20" shape="1.60,-7.20 1.60,7.20"/>
    </edge>
    <edge id=":C_3" function="internal">
        <lane id=":C_3_0" index="0" speed="13.89" length="14.40" width="3.20" shape="-7.20,-1.60 7.20,-1.60"/>
    </edge>

    <edge id="CE" from="C" to="E" priority="1">
        <lane id="CE_0" index="0" speed="13.89" length="192.80" width="3.20" shape="7.20,-1.60 200.00,-1.60"/>
    </edge>
    <edge id="CN" from="C" to="N" priority="2">
        <lane id="CN_0" index="0" speed="13.89" length="192.80" width="3.20" shape="1.60,7.20 1.60,200.00"/>
    </edge>
    <edge id="CS" from="C" to="S" priority="2">
        <lane id="CS_0" index="0" speed="13.89" length="192.80" width="3.20" shape="-1.60,-7.20 -1.60,-200.00"/>
    </edge>
    <edge id="CW" from="C" to="W" priority="1">
        <lane id="CW_0" index="0" speed="13.89" length="192.80" width="3.20" shape="-7.20,1.60 -200.00,1.60"/>
    </edge>
    <edge id="EC" from="E" to="C" priority="1">
        <lane id="EC_0" index="0" speed="13.89" length="192.80" width="3.20" shape="200.00,1.60 7.20,1.60"/>
    </edge>
    <edge id="NC" from="N" to="C" priority="2">
        <lane id="NC_0" index="0" speed="8.00" length="192.80" width="3.20" shape="-1.60,200.00 -1.60,7.20"/>
    </edge>
    <edge id="SC" from="S" to="C" priority="2">
        <lane id="SC_0" index="0" speed="13.89" length="192.80" width="3.20" shape="1.60,-200.00 1.60,-7.20"/>
    </edge>
    <edge id="WC" from="W" to="C" priority="1">
        <lane id="WC_0" index="0" speed="13.89" length="192.80" width="3.20" shape="-200.00,-1.60 -7.20,-1.60"/>
    </edge>

    <junction id="C" type="priority" x="0.00" y="0.00" incLanes="NC_0 EC_0 SC_0 WC_0" intLanes=":C_4_0 :C_1_0 :C_2_0 :C_3_0" shape="-3.20,7.20 3.20,7.20 3.64,4.98 4.20,4.20 4.98,3.64 5.98,3.31 7.20,3.20 7.20,-3.20 4.98,-3.64 4.20,-4.20 3.64,-4.98 3.31,-5.98 3.20,-7.20 -3.20,-7.20 -3.64,-4.98 -4.20,-4.20 -4.98,-3.64 -5.98,-3.31 -7.20,-3.20 -7.20,3.20 -4.98,3.64 -4.20,4.20 -3.64,4.98 -3.31,5.98">
        <request index="0" response="0100" foes="1110" cont="1"/>
        <request index="1" response="0101" foes="0101" cont="0"/>
        <request index="2" response="0000" foes="1011" cont="0"/>
        <request index="3" response="0101" foes="0101" cont="0"/>
    </junction>
    <junction id="E" type="dead_end" x="200.00" y="0.00" incLanes="CE_0" intLanes="" shape="200.00,0.00 200.00,-3.20 200.00,0.00"/>
    <junction id="N" type="dead_end" x="0.00" y="200.00" incLanes="CN_0" intLanes="" shape="0.00,200.00 3.20,200.00 0.00,200.00"/>
    <junction id="S" type="dead_end" x="0.00" y="-200.00" incLanes="CS_0" intLanes="" shape="0.00,-200.00 -3.20,-200.00 0.00,-200.00"/>
    <junction id="W" type="dead_end" x="-200.00" y="0.00" incLanes="CW_0" intLanes="" shape="-200.00,0.00 -200.00,3.20 -200.00,0.00"/>

    <junction id=":C_4_0" type="internal" x="-0.96" y="3.20" incLanes=":C_0_0 SC_0" intLanes=":C_1_0 :C_2_0 :C_3_0"/>

    <connection from="EC" to="CW" fromLane="0" toLane="0" via=":C_1_0" dir="s" state="m" visibility="50.00"/>
    <connection from="NC" to="CE" fromLane="0" toLane="0" via=":C_0_0" dir="l" state="m" visibility="50.00"/>
    <connection from="SC" to="CN" fromLane="0" toLane="0" via=":C_2_0" dir="s" state="M"/>
    <connection from="WC" to="CE" fromLane="0" toLane="0" via=":C_3_0" dir="s" state="m" visibility="50.00"/>

    <connection from=":C_0" to="CE" fromLane="0" toLane="0" via=":C_4_0" dir="l" state="m" visibility="50.00"/>
    <connection from=":C_4" to="CE" fromLane="0" toLane="0" dir="l" state="M"/>
    <connection from=":C_1" to="CW" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_2" to="CN" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_3" to="CE" fromLane="0" toLane="0" dir="s" state="M"/>

</net>
