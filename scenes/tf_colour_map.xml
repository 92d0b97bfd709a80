<scene version="3.0.0">
    <!-- A matplotlib colour map (magma) sampled to the control points of a piecewise-linear colour, with an extinction that hides the air and keeps brain and skull faint around the dense lesions.
         Data: data/tf_phantom_32.vol, a 32³ head-like phantom in uint8 CT units
         (air 0, brain 55-85, skull 130, lesions up to 230), from data/make_tf_data.py.
         The range 0-255 is given so the transfer function means the same for any scan. -->
    <default name="spp" value="1"/>
    <default name="res" value="256"/>
    <default name="integrator" value="raymarch"/>

    <integrator type="$integrator" id="integrator">
        <boolean name="jitter" value="false"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="2.6, -3.4, 1.6" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <shape type="cube" id="head">
        <bsdf type="null"/>
        <medium type="classified" name="interior">
            <volume type="gridvolume" name="volume">
                <string name="filename" value="data/tf_phantom_32.vol"/>
                <!-- the grid's [0, 1]³ onto the cube's [-1, 1]³ -->
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
            </volume>
            <texture type="colourmap" name="transfer_function">
                <string name="name" value="magma"/>
                <string name="opacity" value="0 0, 0.15 0, 0.3 0.3, 0.5 0.5, 0.6 0.5, 0.85 5, 1 5"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="255"/>
            <float name="scale" value="2"/>
        </medium>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="0.9, 0.9, 0.92"/>
    </emitter>
</scene>
