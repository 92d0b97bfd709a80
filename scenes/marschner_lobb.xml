<scene version="3.0.0">
    <!-- The Marschner–Lobb test signal (41³ uint8 .raw; dims and type from its name)
         through the three-colour transfer function, in a volumebox scaled onto [-1, 1]³.
         Data: scenes/data/make_demo_data.py. Renders under raymarch (emission–absorption). -->
    <default name="spp" value="1"/>
    <default name="res" value="256"/>

    <integrator type="raymarch" id="integrator">
        <boolean name="jitter" value="false"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="2.2, 1.8, 2.6" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <default name="file" value="data/marschner_lobb_41x41x41_uint8.raw"/>
    <shape type="volumebox">
        <string name="filename" value="$file"/>
        <!-- 41 voxels of size 2/41 fill [-1, 1]³ -->
        <float name="spacing" value="0.04878048780487805"/>
        <medium type="classified" name="interior">
            <volume type="datavolume" name="volume">
                <string name="filename" value="$file"/>
                <float name="spacing" value="0.04878048780487805"/>
            </volume>
            <texture type="threecolour" name="transfer_function">
                <rgb name="low" value="0.1, 0.2, 0.9"/>
                <rgb name="mid" value="1, 0.75, 0.3"/>
                <rgb name="high" value="0.9, 0.15, 0.1"/>
                <string name="opacity" value="0 0, 0.45 0, 0.5 1, 0.55 0, 1 0"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="255"/>
            <float name="scale" value="40"/>
        </medium>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="0.05"/>
    </emitter>
</scene>
