<edges>
    <edge id="a0_in" from="a0" to="C" numLanes="2" speed="13.89"/>
    <edge id="a0_out" from="C" to="a0" numLanes="2" speed="13.89"/>
    <edge id="a1_in" from="a1" to="C" numLanes="2" speed="13.89"/>
    <edge id="a1_out" from="C" to="a1" numLanes="2" speed="13.89"/>
    <edge id="a2_in" from="a2" to="C" numLanes="2" speed="13.89"/>
    <edge id="a2_out" from="C" to="a2" numLanes="2" speed="13.89"/>
    <edge id="a3_in" from="a3" to="C" numLanes="2" speed="13.89"/>
    <edge id="a3_out" from="C" to="a3" numLanes="2" speed="13.89"/>
</edges>
