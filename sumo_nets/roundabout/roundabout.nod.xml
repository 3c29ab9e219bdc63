<nodes>
    <node id="r0" x="32.00" y="0.00" type="priority"/>
    <node id="a0" x="282.00" y="0.00" type="dead_end"/>
    <node id="r1" x="0.00" y="32.00" type="priority"/>
    <node id="a1" x="0.00" y="282.00" type="dead_end"/>
    <node id="r2" x="-32.00" y="0.00" type="priority"/>
    <node id="a2" x="-282.00" y="0.00" type="dead_end"/>
    <node id="r3" x="-0.00" y="-32.00" type="priority"/>
    <node id="a3" x="-0.00" y="-282.00" type="dead_end"/>
</nodes>
