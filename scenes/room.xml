<!-- A room of meshes for `mi-msdi generate --scene scenes/room.xml` (and `mi-msdi plan --scene`):
     each mesh shape is an object named by its id, coloured by its BSDF; the floor rectangle, the
     sensor and the emitters are not read (the job frames and lights its own scene). It renders as a
     plain Mitsuba scene too: mi.load_file("scenes/room.xml"). -->
<scene version="3.0.0">
    <shape type="ply" id="table">
        <string name="filename" value="assets/table.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <translate x="-1.2" y="0" z="3.5"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.45, 0.28, 0.15"/>
        </bsdf>
    </shape>

    <shape type="cube" id="box">  <!-- a 0.5 m box: the unit cube is [-1, 1]^3 -->
        <transform name="to_world">
            <scale value="0.25"/>
            <translate x="1.0" y="0.25" z="2.5"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.7, 0.2, 0.15"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="floor">
        <transform name="to_world">
            <scale value="6"/>
            <rotate x="1" angle="-90"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.6, 0.6, 0.6"/>
        </bsdf>
    </shape>

    <sensor type="perspective">
        <transform name="to_world">
            <lookat origin="0, 2.5, -3" target="0, 0.5, 2.5" up="0, 1, 0"/>
        </transform>
    </sensor>

    <emitter type="constant">
        <rgb name="radiance" value="1.0"/>
    </emitter>
</scene>
