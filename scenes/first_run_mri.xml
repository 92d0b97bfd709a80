<scene version="3.0.0">
    <!-- The first run's MRI (make render, the README's picture): the MNI ICBM152 2009a
         T1 template (197×233×189 uint8, 1 mm, skull-stripped) inside the nilearn wheel,
         pip install 'mitvol[datasets]', through the mr-t1-brain preset: the cortex as a
         shaded surface under one directional light. Placed with its own affine (RAS+
         millimetres) and scaled by to_world. Any other preset: -D preset=mr-default. -->
    <default name="spp" value="1"/>
    <default name="res" value="384"/>
    <default name="preset" value="mr-t1-brain"/>

    <integrator type="raymarch" id="integrator">
        <boolean name="jitter" value="false"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="-3.2, 2.4, 1.6" target="0, -0.18, 0.1" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <shape type="volumebox">
        <string name="dataset" value="mni152_t1"/>
        <string name="anchor" value="file"/>
        <transform name="to_world"><scale value="0.01"/></transform>
        <medium type="classified" name="interior">
            <volume type="datavolume" name="volume">
                <string name="dataset" value="mni152_t1"/>
                <string name="anchor" value="file"/>
                <transform name="to_world"><scale value="0.01"/></transform>
            </volume>
            <string name="preset" value="$preset"/>
        </medium>
    </shape>

    <emitter type="directional">
        <vector name="direction" value="0.6, -0.4, -0.6"/>
        <rgb name="irradiance" value="1.4"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.04, 0.045, 0.055"/>
    </emitter>
</scene>
