<scene version="3.0.0">
    <!-- A piecewise-linear transfer function in the VTK/ParaView form: colour points and, separately, opacity points given as per-sample opacities at the reference step unit_distance (converted by opacity correction, so the image does not change with step_size).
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
            <texture type="piecewise" name="transfer_function">
                <!-- u r g b: brain flesh-coloured, skull ivory, lesions yellow -->
                <string name="colour" value="0 0 0 0, 0.3 0.8 0.3 0.2, 0.5 0.95 0.92 0.85, 0.75 1 0.8 0.1, 1 1 0.95 0.3"/>
                <!-- u alpha: opacity of one sample at steps of unit_distance (a voxel) -->
                <string name="opacity" value="0 0, 0.15 0, 0.3 0.01, 0.5 0.04, 0.6 0.04, 0.85 0.6, 1 0.6"/>
                <string name="opacity_unit" value="alpha"/>
                <float name="unit_distance" value="0.0625"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="255"/>
            <float name="scale" value="1"/>
        </medium>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="0.02, 0.02, 0.02"/>
    </emitter>
</scene>
