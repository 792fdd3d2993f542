<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0, 2.4, -3.4" target="0, 0.5, 0.4" up="0, 1, 0"/>
    </transform></sensor>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/>
    <scale value="4"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale x="1.5" y="0.15" z="0.3"/>
    <translate y="0.15" z="0.2"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale x="1.5" y="0.3" z="0.3"/>
    <translate y="0.3" z="0.8"/></transform></shape>
  <shape type="cylinder"><point name="p0" x="-0.7" y="0" z="-0.5"/>
    <point name="p1" x="-0.7" y="1.2" z="-0.5"/><float name="radius" value="0.12"/></shape>
  <shape type="cylinder"><point name="p0" x="0.6" y="0" z="-0.4"/>
    <point name="p1" x="0.6" y="1.0" z="-0.4"/><float name="radius" value="0.18"/></shape>
</scene>
