<scene version="3.0.0">
    <!-- Two Gaussian blobs of extinction in a rotated, non-uniformly scaled box,
         in front of a constant environment. Renders under raymarch and, with
         -Dintegrator=volpath, under Mitsuba's volpath (albedo 0: transmittance only). -->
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
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <shape type="cube">
        <transform name="to_world">
            <scale value="0.7, 0.5, 0.6"/>
            <rotate x="0.70710678" y="0.70710678" z="0" angle="30"/>
        </transform>
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/blobs_32.vol"/>
                <transform name="to_world">
                    <!-- [0, 1]³ of the grid onto the cube's [-1, 1]³, then the cube's to_world -->
                    <scale value="2"/>
                    <translate value="-1, -1, -1"/>
                    <scale value="0.7, 0.5, 0.6"/>
                    <rotate x="0.70710678" y="0.70710678" z="0" angle="30"/>
                </transform>
            </volume>
            <float name="scale" value="2"/>
            <rgb name="albedo" value="0"/>
        </medium>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="1.0, 0.9, 0.8"/>
    </emitter>
</scene>
