<edges>
    <edge id="a0_in" from="a0" to="r0" numLanes="2" speed="13.89"/>
    <edge id="a0_out" from="r0" to="a0" numLanes="2" speed="13.89"/>
    <edge id="a1_in" from="a1" to="r1" numLanes="2" speed="13.89"/>
    <edge id="a1_out" from="r1" to="a1" numLanes="2" speed="13.89"/>
    <edge id="a2_in" from="a2" to="r2" numLanes="2" speed="13.89"/>
    <edge id="a2_out" from="r2" to="a2" numLanes="2" speed="13.89"/>
    <edge id="a3_in" from="a3" to="r3" numLanes="2" speed="13.89"/>
    <edge id="a3_out" from="r3" to="a3" numLanes="2" speed="13.89"/>
    <edge id="ring01" from="r0" to="r1" numLanes="2" speed="8.33" shape="32.00,0.00 31.39,6.24 29.56,12.25 26.61,17.78 22.63,22.63 17.78,26.61 12.25,29.56 6.24,31.39 0.00,32.00"/>
    <edge id="ring12" from="r1" to="r2" numLanes="2" speed="8.33" shape="0.00,32.00 -6.24,31.39 -12.25,29.56 -17.78,26.61 -22.63,22.63 -26.61,17.78 -29.56,12.25 -31.39,6.24 -32.00,0.00"/>
    <edge id="ring23" from="r2" to="r3" numLanes="2" speed="8.33" shape="-32.00,0.00 -31.39,-6.24 -29.56,-12.25 -26.61,-17.78 -22.63,-22.63 -17.78,-26.61 -12.25,-29.56 -6.24,-31.39 -0.00,-32.00"/>
    <edge id="ring30" from="r3" to="r0" numLanes="2" speed="8.33" shape="-0.00,-32.00 6.24,-31.39 12.25,-29.56 17.78,-26.61 22.63,-22.63 26.61,-17.78 29.56,-12.25 31.39,-6.24 32.00,-0.00"/>
    <roundabout nodes="r0 r1 r2 r3" edges="ring01 ring12 ring23 ring30"/>
</edges>
