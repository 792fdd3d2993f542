<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="55"/>
    <transform name="to_world"><lookat origin="2.2, 1.6, -2.6" target="0, 0.4, 0" up="0, 1, 0"/>
    </transform></sensor>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/>
    <scale value="3"/></transform></shape>
  <shape type="rectangle"><transform name="to_world"><scale value="3"/>
    <translate z="1.5"/></transform></shape>
  <shape type="rectangle"><transform name="to_world"><rotate y="1" angle="90"/>
    <scale value="3"/><translate x="-1.5"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale value="0.35"/>
    <translate x="-0.8" y="0.35" z="0.9"/></transform></shape>
  <shape type="cube"><transform name="to_world"><scale x="0.2" y="0.6" z="0.2"/>
    <rotate y="1" angle="30"/><translate x="0.4" y="0.6" z="0.3"/></transform></shape>
  <shape type="sphere"><point name="center" x="-0.2" y="0.25" z="-0.3"/>
    <float name="radius" value="0.25"/></shape>
</scene>
