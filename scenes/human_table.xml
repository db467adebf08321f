<!-- Human + table + floor + light. The human is Gaussians (gaussian_human, radiance field);
     the table and the floor are meshes shaded by their BSDFs under the emitters, with shadows
     through the Gaussians' transmittance (integrator gaussian_rf).
         scene = mi.load_file("scenes/human_table.xml", spp=16)
     To pose the human from a generated motion, add
         <string name="motion" value="path/to/motion.npz"/>  and  <integer name="frame" value="..."/>
     inside the gaussian_human shape (paths are relative to this file or absolute). -->
<scene version="3.0.0">
    <default name="aovs" value="false"/>  <!-- aovs=true: + alpha and depth channels -->
    <default name="spp" value="8"/>
    <default name="res" value="256"/>
    <default name="count" value="30000"/>

    <integrator type="gaussian_rf">
        <boolean name="aovs" value="$aovs"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="2.2, 1.8, 4.0" target="0.4, 0.7, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <shape type="gaussian_human" id="human">
        <integer name="count" value="$count"/>
        <transform name="to_world">
            <translate x="-0.4" y="0" z="0.3"/>
        </transform>
    </shape>

    <shape type="ply" id="table">
        <string name="filename" value="assets/table.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <translate x="1.0" y="0" z="0"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.45, 0.28, 0.15"/>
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

    <emitter type="directional" id="sun">
        <vector name="direction" x="-0.4" y="-1" z="-0.5"/>
        <rgb name="irradiance" value="2.5"/>
    </emitter>

    <emitter type="constant" id="sky">
        <rgb name="radiance" value="0.35, 0.4, 0.5"/>
    </emitter>
</scene>
