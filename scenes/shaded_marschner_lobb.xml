<scene version="3.0.0">
    <!-- A shaded grid volume: the Marschner–Lobb signal (41³ uint8) with its iso-surface
         at 0.5 made opaque and lit by Blinn–Phong; the normals are central differences
         of the trilinear grid. The classic test of gradient estimation: the rings
         should be smooth, the aliasing of a 41³ grid shows as ripples.
         Data: scenes/data/make_demo_data.py. -->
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
            <texture type="piecewise" name="transfer_function">
                <string name="colour" value="0 0.9 0.75 0.55"/>
                <string name="opacity" value="0 0, 0.46 0, 0.5 400, 1 400"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="255"/>
            <texture type="blinn_phong" name="shading">
                <float name="k_a" value="0.2"/>
                <float name="k_d" value="0.75"/>
                <float name="k_s" value="0.35"/>
                <float name="shininess" value="25"/>
            </texture>
        </medium>
    </shape>

    <emitter type="directional">
        <vector name="direction" value="-0.5, -0.3, -0.8"/>
        <rgb name="irradiance" value="1.2"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.27, 0.3"/>
    </emitter>
</scene>
