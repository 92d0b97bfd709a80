<scene version="3.0.0">
    <!-- A real MRI: the MNI ICBM152 2009a T1 template (197×233×189 uint8, 1 mm),
         shipped inside the nilearn wheel: needs the optional extra,
         pip install 'mitvol[datasets]'. Placed with its own affine (anchor "file":
         RAS+ millimetres, origin at the anterior commissure), scaled to metres-ish
         by to_world. Bone colour map, tissue above the background noise opaque. -->
    <default name="spp" value="1"/>
    <default name="res" value="256"/>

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
            <texture type="colourmap" name="transfer_function">
                <string name="name" value="bone"/>
                <string name="opacity" value="0 0, 0.25 0, 0.4 0.3, 1 1"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="255"/>
            <float name="scale" value="60"/>
        </medium>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="0.02"/>
    </emitter>
</scene>
