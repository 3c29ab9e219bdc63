<!-- Two-phase plan: opposing approaches green together, left turns permissive (g, yield to oncoming), 20 s green, 3 s yellow, 2 s all-red: cycle 50 s. -->
<tlLogics>
    <tlLogic id="C" type="static" programID="0" offset="0">
        <phase duration="20" state="GGGgrrrrGGGgrrrr" name="north-south green (left turns permissive)"/>
        <phase duration="3" state="yyyyrrrryyyyrrrr" name="north-south yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="20" state="rrrrGGGgrrrrGGGg" name="east-west green (left turns permissive)"/>
        <phase duration="3" state="rrrryyyyrrrryyyy" name="east-west yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrr" name="all red"/>
    </tlLogic>
</tlLogics>
