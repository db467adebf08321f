<!-- Final-render studio: a generated motion, lit Gaussians (gaussian_lit), a floor, a key and a
     fill area light and a sky. Edit by hand:
       - motion: a motion .npz written by `mi-msdi generate` (path relative to this file)
       - frame:  which frame to pose; spp / res: quality
     Render:  mi-msdi render scenes/studio.xml -D motion=../out/demo/motion.npz -D frame=40 --spp 128
     or in Python: mi.load_file("scenes/studio.xml", motion="...", frame=40) after `import mi_msdi; mi_msdi.init()`. -->
<scene version="3.0.0">
    <default name="aovs" value="false"/>  <!-- aovs=true: + alpha and depth channels -->
    <default name="motion" value=""/>  <!-- empty: rest pose -->
    <default name="frame" value="0"/>
    <default name="spp" value="64"/>
    <default name="res" value="384"/>
    <default name="count" value="30000"/>

    <integrator type="gaussian_lit">
        <integer name="ambient_samples" value="1"/>
        <boolean name="aovs" value="$aovs"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="3.0, 1.9, 5.5" target="0, 0.8, 1.5" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/><integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/><rfilter type="gaussian"/>
        </film>
    </sensor>

    <shape type="gaussian_human" id="human">
        <integer name="count" value="$count"/>
        <string name="motion" value="$motion"/>
        <integer name="frame" value="$frame"/>
    </shape>

    <shape type="ply" id="table">
        <string name="filename" value="assets/table.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world"><translate x="0" y="0" z="2"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.55, 0.38, 0.22"/></bsdf>
    </shape>

    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="5"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.5, 0.52"/></bsdf>
    </shape>

    <!-- key light: warm, above front-right -->
    <shape type="rectangle" id="key">
        <transform name="to_world"><scale value="1.2"/><lookat origin="2.5, 4.0, 3.5" target="0, 0.8, 1.5" up="0, 1, 0"/></transform>
        <emitter type="area"><rgb name="radiance" value="9.0, 8.5, 8.0"/></emitter>
    </shape>
    <!-- fill light: cool, from the left -->
    <shape type="rectangle" id="fill">
        <transform name="to_world"><scale value="1.2"/><lookat origin="-3.5, 2.5, 1.0" target="0, 0.8, 1.5" up="0, 1, 0"/></transform>
        <emitter type="area"><rgb name="radiance" value="2.0, 2.2, 2.6"/></emitter>
    </shape>
    <emitter type="constant" id="sky"><rgb name="radiance" value="0.25, 0.3, 0.38"/></emitter>
</scene>
