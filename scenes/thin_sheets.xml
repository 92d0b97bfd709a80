<scene version="3.0.0">
    <!-- Five thin tilted sheets stored at 64×64×32 voxels with spacing 1, 1, 2: the
         volumebox is 64 × 64 × 64, a cube (without the spacing it would be half as
         deep). Absorbing only (Mitsuba's heterogeneous medium), so volpath renders the
         same transmittance: -Dintegrator=volpath. Data: scenes/data/make_demo_data.py. -->
    <default name="integrator" value="raymarch"/>
    <default name="spp" value="4"/>
    <default name="res" value="256"/>

    <integrator type="$integrator" id="integrator">
        <integer name="max_depth" value="1000"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="140, 115, 70" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <shape type="volumebox">
        <string name="filename" value="data/sheets_64x64x32_uint8.raw"/>
        <vector name="spacing" value="1, 1, 2"/>
        <string name="normalize" value="dtype"/>
        <float name="scale" value="0.15"/>
    </shape>

    <emitter type="constant">
        <rgb name="radiance" value="1.0, 0.95, 0.9"/>
    </emitter>
</scene>
