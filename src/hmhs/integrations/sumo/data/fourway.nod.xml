<?xml version="1.0" encoding="UTF-8"?>
<!-- Source of fourway.net.xml (regenerate: python -m hmhs.integrations.sumo.netbuild).
     One unsignalised priority junction C; the north-south road is the major road. -->
<nodes>
    <node id="C" x="0.0" y="0.0" type="priority"/>
    <node id="S" x="0.0" y="-200.0" type="dead_end"/>
    <node id="N" x="0.0" y="200.0" type="dead_end"/>
    <node id="W" x="-200.0" y="0.0" type="dead_end"/>
    <node id="E" x="200.0" y="0.0" type="dead_end"/>
</nodes>
