<scene version="3.0.0">
    <!-- A thin spherical shell (48³ uint8 .npy) as the extinction of Mitsuba's own
         heterogeneous medium, through a datavolume inside a hand-written cube: the
         cube's to_world must be the box's, scale(X·sx/2, Y·sy/2, Z·sz/2) for the
         centred anchor, here 48 · (2/48) / 2 = 1, then the same to_world as the
         datavolume's (a rotation). volumebox does this for you; this scene shows the
         contract. Renders under raymarch and -Dintegrator=volpath (albedo 0).
         Data: scenes/data/make_demo_data.py. -->
    <default name="integrator" value="raymarch"/>
    <default name="spp" value="4"/>
    <default name="res" value="256"/>

    <integrator type="$integrator" id="integrator">
        <integer name="max_depth" value="1000"/>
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

    <shape type="cube">
        <transform name="to_world">
            <scale value="1"/>                              <!-- the box: 48 voxels × 2/48 / 2 -->
            <rotate x="0" y="0" z="1" angle="30"/>          <!-- the datavolume's to_world -->
        </transform>
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="datavolume" name="sigma_t">
                <string name="filename" value="data/shell_48.npy"/>
                <float name="spacing" value="0.041666666666666664"/>
                <string name="normalize" value="dtype"/>
                <transform name="to_world"><rotate x="0" y="0" z="1" angle="30"/></transform>
            </volume>
            <float name="scale" value="6"/>
            <rgb name="albedo" value="0"/>
        </medium>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="1.0, 0.9, 0.8"/>
    </emitter>
</scene>
