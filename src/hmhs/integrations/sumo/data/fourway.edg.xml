<?xml version="1.0" encoding="UTF-8"?>
<!-- Source of fourway.net.xml. Major road N-S (priority 2), minor road W-E (priority 1);
     one lane per direction, 13.89 m/s (50 km/h). The left-turner's approach NC is signed at
     8 m/s, the speed netconvert gives the left-turn lane, so its drivers need not brake to
     turn. Edge ids: <from><to>. -->
<edges>
    <edge id="SC" from="S" to="C" priority="2" numLanes="1" speed="13.89"/>
    <edge id="CN" from="C" to="N" priority="2" numLanes="1" speed="13.89"/>
    <edge id="NC" from="N" to="C" priority="2" numLanes="1" speed="8.00"/>
    <edge id="CS" from="C" to="S" priority="2" numLanes="1" speed="13.89"/>
    <edge id="WC" from="W" to="C" priority="1" numLanes="1" speed="13.89"/>
    <edge id="CE" from="C" to="E" priority="1" numLanes="1" speed="13.89"/>
    <edge id="EC" from="E" to="C" priority="1" numLanes="1" speed="13.89"/>
    <edge id="CW" from="C" to="W" priority="1" numLanes="1" speed="13.89"/>
</edges>
