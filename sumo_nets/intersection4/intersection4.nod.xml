<nodes>
    <node id="C" x="0.00" y="0.00" type="traffic_light" tl="C"/>
    <node id="a0" x="250.00" y="0.00" type="dead_end"/>
    <node id="a1" x="0.00" y="250.00" type="dead_end"/>
    <node id="a2" x="-250.00" y="0.00" type="dead_end"/>
    <node id="a3" x="-0.00" y="-250.00" type="dead_end"/>
</nodes>
