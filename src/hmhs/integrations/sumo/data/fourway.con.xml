<?xml version="1.0" encoding="UTF-8"?>
<!-- Source of fourway.net.xml: the connections the scene uses. Minor links see the whole
     junction area from 50 m (an open, unobstructed intersection; SUMO's default 4.5 m makes
     every minor-road driver slow down to look, whatever its right-of-way behaviour). -->
<connections>
    <connection from="SC" to="CN" fromLane="0" toLane="0"/>
    <connection from="WC" to="CE" fromLane="0" toLane="0" visibility="50"/>
    <connection from="EC" to="CW" fromLane="0" toLane="0" visibility="50"/>
    <connection from="NC" to="CE" fromLane="0" toLane="0" visibility="50"/>
</connections>
