<?xml version="1.0" encoding="UTF-8"?>
<!-- Vehicle types and routes of the four-way SUMO scene (hmhs.integrations.sumo).
     Vehicles are inserted per episode through libsumo (vehicle.add), one per foe route.
     All types: Krauss car following, 5.0 m x 1.8 m, speedDev 0 (the speed factor is the
     type's own; the calibration in calibration.py reads these attributes). -->
<routes>
    <!-- The automated vehicle: driven by hmhs through libsumo with speed mode 0; SUMO's
         accel/decel are not used for it (its input bounds are the scene's). -->
    <vType id="ego" vClass="passenger" length="5.0" width="1.8" minGap="2.5" accel="3.0" decel="6.0"
           emergencyDecel="9.0" sigma="0" tau="1.0" speedFactor="1.0" speedDev="0" color="1,0,0"/>

    <!-- Drivers who yield to the major road (SUMO's default junction model). -->
    <vType id="calm_yield" vClass="passenger" length="5.0" width="1.8" minGap="2.5" accel="1.8"
           decel="3.5" emergencyDecel="7.0" sigma="0.3" tau="1.2" speedFactor="0.9" speedDev="0"
           color="0,0.6,0"/>
    <vType id="brisk_yield" vClass="passenger" length="5.0" width="1.8" minGap="2.5" accel="2.6"
           decel="4.5" emergencyDecel="9.0" sigma="0.5" tau="1.0" speedFactor="1.1" speedDev="0"
           color="0,0.8,0.8"/>
    <!-- Impatient drivers: yield at first, accept ever smaller gaps while they wait, and
         ignore a foe with right of way with probability 0.3 in every step. -->
    <vType id="impatient" vClass="passenger" length="5.0" width="1.8" minGap="2.5" accel="2.2"
           decel="4.0" emergencyDecel="8.0" sigma="0.4" tau="1.0" speedFactor="1.0" speedDev="0"
           impatience="1.0" jmIgnoreFoeProb="0.3" jmIgnoreFoeSpeed="50" color="1,0.6,0"/>
    <!-- Drivers who ignore the right of way altogether. -->
    <vType id="ignore_foe" vClass="passenger" length="5.0" width="1.8" minGap="2.5" accel="2.6"
           decel="4.5" emergencyDecel="9.0" sigma="0.5" tau="1.0" speedFactor="1.1" speedDev="0"
           jmIgnoreFoeProb="1.0" jmIgnoreFoeSpeed="50" jmIgnoreJunctionFoeProb="1.0" color="0.6,0,0.6"/>

    <!-- The automated vehicle goes straight north on the major road; it crosses the two
         lanes of the minor road and meets the oncoming left-turner from the north. -->
    <route id="ego" edges="SC CN"/>
    <route id="cross_we" edges="WC CE"/>
    <route id="cross_ew" edges="EC CW"/>
    <route id="left_ns" edges="NC CE"/>
</routes>
