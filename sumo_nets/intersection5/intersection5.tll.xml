<!-- One protected phase per approach (all its movements green), 14 s green, 3 s yellow, 2 s all-red: cycle 95 s. One state character per link index of netconvert's connection order. -->
<tlLogics>
    <tlLogic id="C" type="static" programID="0" offset="0">
        <phase duration="14" state="GGGGGrrrrrrrrrrrrrrrrrrrrr" name="a0_in green"/>
        <phase duration="3" state="yyyyyrrrrrrrrrrrrrrrrrrrrr" name="a0_in yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="14" state="rrrrrGGGGGrrrrrrrrrrrrrrrr" name="a1_in green"/>
        <phase duration="3" state="rrrrryyyyyrrrrrrrrrrrrrrrr" name="a1_in yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="14" state="rrrrrrrrrrGGGGGGrrrrrrrrrr" name="a2_in green"/>
        <phase duration="3" state="rrrrrrrrrryyyyyyrrrrrrrrrr" name="a2_in yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="14" state="rrrrrrrrrrrrrrrrGGGGGrrrrr" name="a3_in green"/>
        <phase duration="3" state="rrrrrrrrrrrrrrrryyyyyrrrrr" name="a3_in yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="14" state="rrrrrrrrrrrrrrrrrrrrrGGGGG" name="a4_in green"/>
        <phase duration="3" state="rrrrrrrrrrrrrrrrrrrrryyyyy" name="a4_in yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrrrrrrrrrrrr" name="all red"/>
    </tlLogic>
</tlLogics>
