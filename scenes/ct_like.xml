<scene version="3.0.0">
    <!-- The procedural CT-like scan (a potted tree, 128³ uint8 .nrrd, mostly empty)
         through a colour map, in a volumebox. Scaling the box keeps the file's own
         spacing (1) and makes the scene about 2 units wide.
         Data: scenes/data/make_demo_data.py; the 256³ benchmark version is
         mitvol.volumes.procedural.ct_like(). -->
    <default name="spp" value="1"/>
    <default name="res" value="256"/>

    <integrator type="raymarch" id="integrator">
        <boolean name="jitter" value="false"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="3.2, -2.0, 1.2" target="0, 0, 0" up="0, 0, 1"/>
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
            <texture type="colourmap" name="transfer_function">
                <string name="name" value="viridis"/>
                <string name="opacity" value="0 0, 0.15 0, 0.3 0.6, 1 1"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="255"/>
            <float name="scale" value="30"/>
        </medium>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="0.02"/>
    </emitter>
</scene>
