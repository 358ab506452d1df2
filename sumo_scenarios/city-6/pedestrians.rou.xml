<?xml version="1.0" encoding="UTF-8"?>

<routes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/routes_file.xsd">
    <person id="0" depart="0.00">
        <walk from="E5F5" to="E6E5"/>
    </person>
    <person id="1" depart="1.00">
        <walk from="B1B2" to="E2E1"/>
    </person>
    <person id="2" depart="2.00">
        <walk from="D3C3" to="E5D5"/>
    </person>
    <person id="3" depart="3.00">
        <walk from="C6C5" to="E5E4"/>
    </person>
    <person id="4" depart="4.00">
        <walk from="C3D3" to="E6D6"/>
    </person>
    <person id="5" depart="5.00">
        <walk from="E4D4" to="D1D6"/>
    </person>
    <person id="6" depart="6.00">
        <walk from="D5C5" to="E2F2"/>
    </person>
    <person id="7" depart="7.00">
        <walk from="C1C6" to="D5D4"/>
    </person>
    <person id="8" depart="8.00">
        <walk from="E6D6" to="C3C4"/>
    </person>
    <person id="9" depart="9.00">
        <walk from="E6D6" to="E3D3"/>
    </person>
    <person id="10" depart="10.00">
        <walk from="F1F2" to="C5C6"/>
    </person>
    <person id="11" depart="11.00">
        <walk from="B4B5" to="E6D6"/>
    </person>
    <person id="12" depart="12.00">
        <walk from="E6D6" to="D2D3"/>
    </person>
    <person id="13" depart="13.00">
        <walk from="B4B5" to="C1D1"/>
    </person>
    <person id="14" depart="14.00">
        <walk from="E1E6" to="C4C3"/>
    </person>
    <person id="15" depart="15.00">
        <walk from="F5E5" to="D6D1"/>
    </person>
    <person id="16" depart="16.00">
        <walk from="C1D1" to="E2D2"/>
    </person>
    <person id="17" depart="17.00">
        <walk from="C6B6" to="F4F3"/>
    </person>
    <person id="18" depart="18.00">
        <walk from="F3F4" to="D4D3"/>
    </person>
    <person id="19" depart="19.00">
        <walk from="E1F1" to="E3E2"/>
    </person>
    <person id="20" depart="20.00">
        <walk from="B2B1" to="C6C1"/>
    </person>
    <person id="21" depart="21.00">
        <walk from="D6D5" to="C4C5"/>
    </person>
    <person id="22" depart="22.00">
        <walk from="D6D1" to="B4B3"/>
    </person>
    <person id="23" depart="23.00">
        <walk from="F2F3" to="D4D5"/>
    </person>
    <person id="24" depart="24.00">
        <walk from="B5B4" to="E2E1"/>
    </person>
    <person id="25" depart="25.00">
        <walk from="C4D4" to="C1D1"/>
    </person>
    <person id="26" depart="26.00">
        <walk from="D3D4" to="B5C5"/>
    </person>
    <person id="27" depart="27.00">
        <walk from="C2B2" to="F2E2"/>
    </person>
    <person id="28" depart="28.00">
        <walk from="E3E2" to="B1B6"/>
    </person>
    <person id="29" depart="29.00">
        <walk from="E5E6" to="B1B6"/>
    </person>
    <person id="30" depart="30.00">
        <walk from="C5C4" to="F3F2"/>
    </person>
    <person id="31" depart="31.00">
        <walk from="E1D1" to="C4D4"/>
    </person>
    <person id="32" depart="32.00">
        <walk from="C6C5" to="D1C1"/>
    </person>
    <person id="33" depart="33.00">
        <walk from="B5B6" to="F6F5"/>
    </person>
    <person id="34" depart="34.00">
        <walk from="B2C2" to="D1E1"/>
    </person>
    <person id="35" depart="35.00">
        <walk from="E4E5" to="D1C1"/>
    </person>
    <person id="36" depart="36.00">
        <walk from="F6E6" to="C3B3"/>
    </person>
    <person id="37" depart="37.00">
        <walk from="F6E6" to="F3E3"/>
    </person>
    <person id="38" depart="38.00">
        <walk from="E2E3" to="F3E3"/>
    </person>
    <person id="39" depart="39.00">
        <walk from="D2D3" to="E6F6"/>
    </person>
    <person id="40" depart="40.00">
        <walk from="E5F5" to="D4D3"/>
    </person>
    <person id="41" depart="41.00">
        <walk from="D1D6" to="B4B3"/>
    </person>
    <person id="42" depart="42.00">
        <walk from="E4E5" to="C3C4"/>
    </person>
    <person id="43" depart="43.00">
        <walk from="D3D4" to="E5E6"/>
    </person>
    <person id="44" depart="44.00">
        <walk from="B5B6" to="D6D1"/>
    </person>
    <person id="45" depart="45.00">
        <walk from="C6B6" to="C3C2"/>
    </person>
    <person id="46" depart="46.00">
        <walk from="D2D3" to="F4F3"/>
    </person>
    <person id="47" depart="47.00">
        <walk from="C3C2" to="D1D6"/>
    </person>
    <person id="48" depart="48.00">
        <walk from="F2F1" to="E1D1"/>
    </person>
    <person id="49" depart="49.00">
        <walk from="D3D2" to="B6B1"/>
    </person>
    <person id="50" depart="50.00">
        <walk from="C6C5" to="C4D4"/>
    </person>
    <person id="51" depart="51.00">
        <walk from="E6D6" to="C5B5"/>
    </person>
    <person id="52" depart="52.00">
        <walk from="E2E1" to="F5F6"/>
    </person>
    <person id="53" depart="53.00">
        <walk from="F4E4" to="C6C5"/>
    </person>
    <person id="54" depart="54.00">
        <walk from="D6E6" to="C5B5"/>
    </person>
    <person id="55" depart="55.00">
        <walk from="D1D2" to="D3D4"/>
    </person>
    <person id="56" depart="56.00">
        <walk from="E5F5" to="F4F5"/>
    </person>
    <person id="57" depart="57.00">
        <walk from="C4C3" to="B1B2"/>
    </person>
    <person id="58" depart="58.00">
        <walk from="D2D3" to="B3B2"/>
    </person>
    <person id="59" depart="59.00">
        <walk from="B2B1" to="E5E4"/>
    </person>
    <person id="60" depart="60.00">
        <walk from="B5B4" to="E3F3"/>
    </person>
    <person id="61" depart="61.00">
        <walk from="C6C1" to="F4F5"/>
    </person>
    <person id="62" depart="62.00">
        <walk from="F1F6" to="B3B2"/>
    </person>
    <person id="63" depart="63.00">
        <walk from="C1C6" to="F5E5"/>
    </person>
    <person id="64" depart="64.00">
        <walk from="E5E6" to="E6E1"/>
    </person>
    <person id="65" depart="65.00">
        <walk from="B4B5" to="C6C1"/>
    </person>
    <person id="66" depart="66.00">
        <walk from="B6B1" to="E1E2"/>
    </person>
    <person id="67" depart="67.00">
        <walk from="E1E2" to="B4B5"/>
    </person>
    <person id="68" depart="68.00">
        <walk from="B4C4" to="E1F1"/>
    </person>
    <person id="69" depart="69.00">
        <walk from="D2E2" to="F3F2"/>
    </person>
    <person id="70" depart="70.00">
        <walk from="E1E2" to="E3E2"/>
    </person>
    <person id="71" depart="71.00">
        <walk from="B5B6" to="E6F6"/>
    </person>
    <person id="72" depart="72.00">
        <walk from="B4B3" to="E1D1"/>
    </person>
    <person id="73" depart="73.00">
        <walk from="F3E3" to="D2D3"/>
    </person>
    <person id="74" depart="74.00">
        <walk from="E3D3" to="E5F5"/>
    </person>
    <person id="75" depart="75.00">
        <walk from="B5C5" to="F4F5"/>
    </person>
    <person id="76" depart="76.00">
        <walk from="F3F4" to="D2D1"/>
    </person>
    <person id="77" depart="77.00">
        <walk from="E5E6" to="D2D3"/>
    </person>
    <person id="78" depart="78.00">
        <walk from="B3B2" to="E6D6"/>
    </person>
    <person id="79" depart="79.00">
        <walk from="F6E6" to="C4B4"/>
    </person>
    <person id="80" depart="80.00">
        <walk from="F4F5" to="B4B3"/>
    </person>
    <person id="81" depart="81.00">
        <walk from="F1F6" to="C4B4"/>
    </person>
    <person id="82" depart="82.00">
        <walk from="F5F6" to="D2C2"/>
    </person>
    <person id="83" depart="83.00">
        <walk from="F4E4" to="B2B1"/>
    </person>
    <person id="84" depart="84.00">
        <walk from="B4B3" to="E6E5"/>
    </person>
    <person id="85" depart="85.00">
        <walk from="E1E6" to="D4E4"/>
    </person>
    <person id="86" depart="86.00">
        <walk from="C6C5" to="B2C2"/>
    </person>
    <person id="87" depart="87.00">
        <walk from="F6F5" to="E5D5"/>
    </person>
    <person id="88" depart="88.00">
        <walk from="F5E5" to="E3E2"/>
    </person>
    <person id="89" depart="89.00">
        <walk from="C5D5" to="B3C3"/>
    </person>
    <person id="90" depart="90.00">
        <walk from="E4E3" to="B5B4"/>
    </person>
    <person id="91" depart="91.00">
        <walk from="D5D4" to="D3C3"/>
    </person>
    <person id="92" depart="92.00">
        <walk from="B3B4" to="D4D5"/>
    </person>
    <person id="93" depart="93.00">
        <walk from="B2B1" to="D4D5"/>
    </person>
    <person id="94" depart="94.00">
        <walk from="B6B5" to="C4B4"/>
    </person>
    <person id="95" depart="95.00">
        <walk from="B6B5" to="D5E5"/>
    </person>
    <person id="96" depart="96.00">
        <walk from="C6D6" to="C2C3"/>
    </person>
    <person id="97" depart="97.00">
        <walk from="C2C1" to="D5D6"/>
    </person>
    <person id="98" depart="98.00">
        <walk from="F3F4" to="D1E1"/>
    </person>
    <person id="99" depart="99.00">
        <walk from="C2D2" to="D5E5"/>
    </person>
    <person id="100" depart="100.00">
        <walk from="C1C6" to="C5C4"/>
    </person>
    <person id="101" depart="101.00">
        <walk from="C6D6" to="D2D1"/>
    </person>
    <person id="102" depart="102.00">
        <walk from="D1C1" to="F6F5"/>
    </person>
    <person id="103" depart="103.00">
        <walk from="D5D4" to="E2E1"/>
    </person>
    <person id="104" depart="104.00">
        <walk from="E3F3" to="E1F1"/>
    </person>
    <person id="105" depart="105.00">
        <walk from="E2E1" to="F6E6"/>
    </person>
    <person id="106" depart="106.00">
        <walk from="B6C6" to="E1E2"/>
    </person>
    <person id="107" depart="107.00">
        <walk from="C6D6" to="B3B2"/>
    </person>
    <person id="108" depart="108.00">
        <walk from="B2B3" to="E4F4"/>
    </person>
    <person id="109" depart="109.00">
        <walk from="B5B4" to="E3E4"/>
    </person>
    <person id="110" depart="110.00">
        <walk from="B4B5" to="C6C1"/>
    </person>
    <person id="111" depart="111.00">
        <walk from="B2B1" to="D5C5"/>
    </person>
    <person id="112" depart="112.00">
        <walk from="E5E6" to="C2C3"/>
    </person>
    <person id="113" depart="113.00">
        <walk from="D5E5" to="F4E4"/>
    </person>
    <person id="114" depart="114.00">
        <walk from="C4C3" to="D3C3"/>
    </person>
    <person id="115" depart="115.00">
        <walk from="E4D4" to="F2E2"/>
    </person>
    <person id="116" depart="116.00">
        <walk from="C1B1" to="E2E1"/>
    </person>
    <person id="117" depart="117.00">
        <walk from="F6F1" to="B2C2"/>
    </person>
    <person id="118" depart="118.00">
        <walk from="E2F2" to="E4D4"/>
    </person>
    <person id="119" depart="119.00">
        <walk from="E2D2" to="C4B4"/>
    </person>
    <person id="120" depart="120.00">
        <walk from="D2D1" to="C1D1"/>
    </person>
    <person id="121" depart="121.00">
        <walk from="F1F6" to="E5E6"/>
    </person>
    <person id="122" depart="122.00">
        <walk from="E5F5" to="C2C1"/>
    </person>
    <person id="123" depart="123.00">
        <walk from="D6D1" to="C3C2"/>
    </person>
    <person id="124" depart="124.00">
        <walk from="E5F5" to="E4E5"/>
    </person>
    <person id="125" depart="125.00">
        <walk from="F6F5" to="E3E4"/>
    </person>
    <person id="126" depart="126.00">
        <walk from="E2F2" to="E5E4"/>
    </person>
    <person id="127" depart="127.00">
        <walk from="B4B5" to="D6D5"/>
    </person>
    <person id="128" depart="128.00">
        <walk from="B2B1" to="C6C1"/>
    </person>
    <person id="129" depart="129.00">
        <walk from="B5B4" to="F5E5"/>
    </person>
    <person id="130" depart="130.00">
        <walk from="B2B1" to="F4E4"/>
    </person>
    <person id="131" depart="131.00">
        <walk from="F5E5" to="D2D1"/>
    </person>
    <person id="132" depart="132.00">
        <walk from="E6F6" to="B2C2"/>
    </person>
    <person id="133" depart="133.00">
        <walk from="E6F6" to="B4B3"/>
    </person>
    <person id="134" depart="134.00">
        <walk from="D6D1" to="C3D3"/>
    </person>
    <person id="135" depart="135.00">
        <walk from="B5C5" to="D1E1"/>
    </person>
    <person id="136" depart="136.00">
        <walk from="C1C2" to="F6E6"/>
    </person>
    <person id="137" depart="137.00">
        <walk from="D5D6" to="E1E2"/>
    </person>
    <person id="138" depart="138.00">
        <walk from="B5C5" to="F2F3"/>
    </person>
    <person id="139" depart="139.00">
        <walk from="C1C6" to="D2D3"/>
    </person>
    <person id="140" depart="140.00">
        <walk from="F5E5" to="E6E1"/>
    </person>
    <person id="141" depart="141.00">
        <walk from="D4D3" to="B5B4"/>
    </person>
    <person id="142" depart="142.00">
        <walk from="D6D5" to="D3D2"/>
    </person>
    <person id="143" depart="143.00">
        <walk from="F2E2" to="D4E4"/>
    </person>
    <person id="144" depart="144.00">
        <walk from="E3D3" to="E6E1"/>
    </person>
    <person id="145" depart="145.00">
        <walk from="D3C3" to="F1E1"/>
    </person>
    <person id="146" depart="146.00">
        <walk from="F3F2" to="B6B5"/>
    </person>
    <person id="147" depart="147.00">
        <walk from="F4E4" to="F2E2"/>
    </person>
    <person id="148" depart="148.00">
        <walk from="F1F6" to="C5C6"/>
    </person>
    <person id="149" depart="149.00">
        <walk from="C3C2" to="B5C5"/>
    </person>
    <person id="150" depart="150.00">
        <walk from="C6C5" to="F1F6"/>
    </person>
    <person id="151" depart="151.00">
        <walk from="E1E2" to="E5D5"/>
    </person>
    <person id="152" depart="152.00">
        <walk from="F4F3" to="B4B3"/>
    </person>
    <person id="153" depart="153.00">
        <walk from="F3F4" to="F1E1"/>
    </person>
    <person id="154" depart="154.00">
        <walk from="D4D5" to="F5F4"/>
    </person>
    <person id="155" depart="155.00">
        <walk from="D4D5" to="E5E4"/>
    </person>
    <person id="156" depart="156.00">
        <walk from="D3D4" to="C6C1"/>
    </person>
    <person id="157" depart="157.00">
        <walk from="F6F5" to="F1E1"/>
    </person>
    <person id="158" depart="158.00">
        <walk from="D6D1" to="F2E2"/>
    </person>
    <person id="159" depart="159.00">
        <walk from="E2D2" to="E6D6"/>
    </person>
    <person id="160" depart="160.00">
        <walk from="B4C4" to="D6E6"/>
    </person>
    <person id="161" depart="161.00">
        <walk from="E3F3" to="B6B5"/>
    </person>
    <person id="162" depart="162.00">
        <walk from="D4C4" to="B5B4"/>
    </person>
    <person id="163" depart="163.00">
        <walk from="E3D3" to="E5E6"/>
    </person>
    <person id="164" depart="164.00">
        <walk from="B4B3" to="F6E6"/>
    </person>
    <person id="165" depart="165.00">
        <walk from="E2E1" to="B5B6"/>
    </person>
    <person id="166" depart="166.00">
        <walk from="E4E3" to="D2E2"/>
    </person>
    <person id="167" depart="167.00">
        <walk from="B4C4" to="E1D1"/>
    </person>
    <person id="168" depart="168.00">
        <walk from="D2E2" to="E6D6"/>
    </person>
    <person id="169" depart="169.00">
        <walk from="D5E5" to="E4E3"/>
    </person>
    <person id="170" depart="170.00">
        <walk from="F5F6" to="E1E2"/>
    </person>
    <person id="171" depart="171.00">
        <walk from="F3F4" to="C3D3"/>
    </person>
    <person id="172" depart="172.00">
        <walk from="B1B2" to="F2F3"/>
    </person>
    <person id="173" depart="173.00">
        <walk from="B2B1" to="F6F5"/>
    </person>
    <person id="174" depart="174.00">
        <walk from="D2E2" to="B3B2"/>
    </person>
    <person id="175" depart="175.00">
        <walk from="C6D6" to="E1E2"/>
    </person>
    <person id="176" depart="176.00">
        <walk from="B4C4" to="F1E1"/>
    </person>
    <person id="177" depart="177.00">
        <walk from="B6B1" to="E2E3"/>
    </person>
    <person id="178" depart="178.00">
        <walk from="D3C3" to="D1D2"/>
    </person>
    <person id="179" depart="179.00">
        <walk from="B1C1" to="D4E4"/>
    </person>
    <person id="180" depart="180.00">
        <walk from="F1E1" to="B4C4"/>
    </person>
    <person id="181" depart="181.00">
        <walk from="D2D3" to="B1B6"/>
    </person>
    <person id="182" depart="182.00">
        <walk from="F6F5" to="F5F6"/>
    </person>
    <person id="183" depart="183.00">
        <walk from="E2F2" to="D3D2"/>
    </person>
    <person id="184" depart="184.00">
        <walk from="E3E4" to="E5F5"/>
    </person>
    <person id="185" depart="185.00">
        <walk from="F6F1" to="F2E2"/>
    </person>
    <person id="186" depart="186.00">
        <walk from="D2D1" to="C3C2"/>
    </person>
    <person id="187" depart="187.00">
        <walk from="D5C5" to="F2F3"/>
    </person>
    <person id="188" depart="188.00">
        <walk from="D2D3" to="F6E6"/>
    </person>
    <person id="189" depart="189.00">
        <walk from="E3F3" to="B2B3"/>
    </person>
    <person id="190" depart="190.00">
        <walk from="E4E5" to="E2E1"/>
    </person>
    <person id="191" depart="191.00">
        <walk from="E1E2" to="B1B2"/>
    </person>
    <person id="192" depart="192.00">
        <walk from="F2F1" to="D3E3"/>
    </person>
    <person id="193" depart="193.00">
        <walk from="D4E4" to="C1B1"/>
    </person>
    <person id="194" depart="194.00">
        <walk from="C2B2" to="C4C5"/>
    </person>
    <person id="195" depart="195.00">
        <walk from="E4D4" to="E3E2"/>
    </person>
    <person id="196" depart="196.00">
        <walk from="F2F3" to="C2C1"/>
    </person>
    <person id="197" depart="197.00">
        <walk from="E4D4" to="D6D5"/>
    </person>
    <person id="198" depart="198.00">
        <walk from="B4B3" to="F2F1"/>
    </person>
    <person id="199" depart="199.00">
        <walk from="C1C2" to="F4E4"/>
    </person>
</routes>
