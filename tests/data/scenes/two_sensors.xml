<scene version="3.0.0">
  <sensor type="perspective" id="a">
    <float name="fov" value="45"/>
    <float name="near_clip" value="0.1"/>
    <float name="far_clip" value="50"/>
    <transform name="to_world">
      <lookat origin="0, 1, -4" target="0, 0.5, 0" up="0, 1, 0"/>
    </transform>
  </sensor>
  <sensor type="perspective" id="b">
    <float name="fov" value="30"/>
    <transform name="to_world">
      <lookat origin="2, 1, -4" target="0, 0.5, 0" up="0, 1, 0"/>
    </transform>
  </sensor>
  <shape type="rectangle" id="floor">
    <transform name="to_world"><rotate x="1" angle="-90"/><scale value="5"/></transform>
  </shape>
  <shape type="sphere" id="ball">
    <point name="center" x="0" y="0.5" z="0"/><float name="radius" value="SIZE"/>
  </shape>
</scene>
