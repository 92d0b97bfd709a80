<scene version="3.0.0">
    <!-- The first run (make render, the README's picture): the procedural CT-like scan
         (a potted tree, 128³ uint8) through the ct-bone preset, shaded by Blinn–Phong
         under one directional light. The scan's values are uint8; rescale_slope and
         rescale_intercept give them in Hounsfield units (HU = 12·v − 1000: air −1000,
         leaves about −230 to 70, soil 380, trunk 840, pot 1760), so that the preset's
         points, which are HU, apply. Any other preset: -D preset=ct-muscle.
         Data: scenes/data/make_demo_data.py. -->
    <default name="spp" value="1"/>
    <default name="res" value="384"/>
    <default name="preset" value="ct-bone"/>

    <integrator type="raymarch" id="integrator">
        <boolean name="jitter" value="false"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="31"/>
        <transform name="to_world">
            <lookat origin="3.2, -2.0, 1.2" target="0, 0.02, -0.14" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <default name="file" value="data/ct_like.nrrd"/>
    <shape type="volumebox">
        <string name="filename" value="$file"/>
        <transform name="to_world"><scale value="0.015625"/></transform>
        <medium type="classified" name="interior">
            <volume type="datavolume" name="volume">
                <string name="filename" value="$file"/>
                <transform name="to_world"><scale value="0.015625"/></transform>
            </volume>
            <string name="preset" value="$preset"/>
            <float name="rescale_slope" value="12"/>
            <float name="rescale_intercept" value="-1000"/>
        </medium>
    </shape>

    <emitter type="directional">
        <vector name="direction" value="-0.6, 0.5, -0.6"/>
        <rgb name="irradiance" value="1.4"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.04, 0.045, 0.055"/>
    </emitter>
</scene>
