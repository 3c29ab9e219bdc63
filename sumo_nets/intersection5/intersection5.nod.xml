<nodes>
    <node id="C" x="0.00" y="0.00" type="traffic_light" tl="C"/>
    <node id="a0" x="8.72" y="249.85" type="dead_end"/>
    <node id="a1" x="244.54" y="51.98" type="dead_end"/>
    <node id="a2" x="125.00" y="-216.51" type="dead_end"/>
    <node id="a3" x="-185.79" y="-167.28" type="dead_end"/>
    <node id="a4" x="-226.58" y="105.65" type="dead_end"/>
</nodes>
