<!-- A Gaussian-only scene: the embedded procedural Gaussian human in rest pose, rendered as a
     radiance field. Load it after `mi_msdi.init()` (which registers the plugins):
         scene = mi.load_file("scenes/gaussian_human.xml", spp=4)
     Parameters (override with mi.load_file(..., name=value)): spp, res, count, motion, frame. -->
<scene version="3.0.0">
    <default name="aovs" value="false"/>  <!-- aovs=true: + alpha and depth channels -->
    <default name="spp" value="4"/>
    <default name="res" value="256"/>
    <default name="count" value="30000"/>
    <default name="frame" value="0"/>

    <integrator type="gaussian_rf">
        <integer name="max_depth" value="64"/>
        <boolean name="aovs" value="$aovs"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, 1.3, 4.2" target="0, 0.9, 0" up="0, 1, 0"/>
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
        <string name="gaussians" value="procedural"/>
        <string name="body" value="mannequin"/>
        <integer name="count" value="$count"/>
        <integer name="frame" value="$frame"/>
    </shape>
</scene>
